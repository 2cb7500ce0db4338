"""Poses and wrenches between franky's frames and the suite's convention (fawam.suite).

The suite's pose is the wrist (F/T sensor) frame in the world: [x, y, z, rx, ry, rz] with
R = Rx(rx) Ry(ry) Rz(rz) (fawam.suite.rotation_matrix), the tool pointing down -z of the wrist
frame. On the arm the chain is

    world_T_wrist = world_T_base @ base_T_flange @ flange_T_wrist
    base_T_flange = O_T_EE @ inv(F_T_EE)        (libfranka's RobotState, franky's Affine matrices)

and the impedance motion tracks the end effector frame EE, so a target wrist pose becomes
O_T_EE = inv(world_T_base) @ world_T_wrist @ inv(flange_T_wrist) @ F_T_EE. Everything here is
plain 4x4 numpy; nothing imports franky.
"""

from __future__ import annotations

import numpy as np

from fawam.suite import rotation_angles, rotation_matrix


def pose_matrix(pose) -> np.ndarray:
    """[4, 4] homogeneous transform of a pose [x, y, z, rx, ry, rz]."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"a pose is 6 finite numbers [x, y, z, rx, ry, rz], got {pose!r}")
    T = np.eye(4)
    T[:3, :3] = rotation_matrix(p[3:])
    T[:3, 3] = p[:3]
    return T


def matrix_pose(T: np.ndarray) -> np.ndarray:
    """[6] pose of a [4, 4] transform (angles as fawam.suite.rotation_angles gives them)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[:3, 3], rotation_angles(T[:3, :3])])


def invert(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ p
    return out


def wrench_on_tool(k_f_ext_hat_k, wrist_T_k: np.ndarray) -> np.ndarray:
    """libfranka's estimated external wrench -> the suite's: environment on tool, wrist frame.

    `K_F_ext_hat_K` is the wrench the robot applies to the environment, at and in the stiffness
    frame K (libfranka's RobotState documentation); the environment on the tool is its negative.
    Moved to the wrist frame S: f_S = R f_K and tau_S = R tau_K + p x f_S, with (R, p) = S_T_K.
    """
    w = -np.asarray(k_f_ext_hat_k, dtype=np.float64).reshape(6)
    R, p = wrist_T_k[:3, :3], wrist_T_k[:3, 3]
    f = R @ w[:3]
    return np.concatenate([f, R @ w[3:] + np.cross(p, f)])


def hinge_rates(angles, omega_world) -> np.ndarray:
    """d/dt of the XYZ hinge angles for the angular velocity `omega_world` (world frame).

    With R = Rx(a) Ry(b) Rz(c): omega = ex a' + Rx(a) ey b' + Rx(a) Ry(b) ez c' (least squares,
    so the gimbal-lock pose b = +-pi/2 gives a finite answer). This is the simulator's proprio
    velocity: the hinge joints' rates (fawam.sim.env, tool_velocity).
    """
    a, b, _ = np.asarray(angles, dtype=np.float64)
    Rx = rotation_matrix([a, 0.0, 0.0])
    Rxy = rotation_matrix([a, b, 0.0])
    E = np.stack([np.array([1.0, 0.0, 0.0]), Rx[:, 1], Rxy[:, 2]], axis=1)
    return np.linalg.lstsq(E, np.asarray(omega_world, dtype=np.float64), rcond=None)[0]
