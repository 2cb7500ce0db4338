"""The robot of the suite: a floating 6-DoF tool under a Cartesian impedance controller.

Three slide joints and three hinge joints carry a tool body; the F/T sensor site sits at the
wrist (the joint-chain origin), the tool hangs below it. The chain origin is the world origin,
so the joint positions *are* the wrist pose: position in metres and XYZ hinge angles in
radians (R = Rx(rx) Ry(ry) Rz(rz)). A Franka in Cartesian impedance mode with a configured
load is modelled by MuJoCo position actuators (stiffness kp, damping kv, integrated
implicitly) plus gravity compensation of every robot body: the controller cancels the weight
in joint space, so the wrist sensor still reads the tool's weight, as a real sensor does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Physics rate chosen so that 120 Hz wrench and 30 Hz frames land on whole steps.
PHYSICS_HZ = 480.0
WRENCH_HZ = 120.0
CONTROL_HZ = 30.0
STEPS_PER_WRENCH = int(PHYSICS_HZ // WRENCH_HZ)  # 4
WRENCH_PER_CONTROL = int(WRENCH_HZ // CONTROL_HZ)  # 4

JOINTS = ("tool_x", "tool_y", "tool_z", "tool_rx", "tool_ry", "tool_rz")


@dataclass(frozen=True)
class ImpedanceGains:
    """Cartesian impedance of the wrist (per axis), as set on a Franka."""

    kp_trans_n_per_m: float = 2000.0
    kv_trans_ns_per_m: float = 90.0
    kp_rot_nm_per_rad: float = 30.0
    kv_rot_nms_per_rad: float = 1.2

    def validate(self) -> None:
        for name, v in self.__dict__.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ImpedanceGains.{name} must be a positive finite number, got {v}")


@dataclass(frozen=True)
class ToolSpec:
    """Geometry of the tool below the wrist sensor, in the wrist frame (tool points down -z)."""

    geoms_xml: str
    contact_geoms: tuple[str, ...]
    wrist_camera_pos: tuple[float, float, float] = (0.0, -0.09, 0.03)
    wrist_camera_xyaxes: tuple[float, ...] = (1, 0, 0, 0, 0.55, 0.835)


def euler_xyz_to_mat(angles: np.ndarray) -> np.ndarray:
    """Rotation of the hinge chain: R = Rx(a) @ Ry(b) @ Rz(c)."""
    a, b, c = angles
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


def rot_x(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def quat_y(theta: float) -> np.ndarray:
    """MuJoCo (w, x, y, z) quaternion of rot_y(theta)."""
    return np.array([np.cos(theta / 2), 0.0, np.sin(theta / 2), 0.0])


def mat_to_euler_xyz(R: np.ndarray) -> np.ndarray:
    """Hinge angles (a, b, c) with R = Rx(a) Ry(b) Rz(c): the inverse of euler_xyz_to_mat."""
    b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    return np.array([np.arctan2(-R[1, 2], R[2, 2]), b, np.arctan2(-R[0, 1], R[0, 0])])


def robot_xml(tool: ToolSpec, gains: ImpedanceGains, workspace_lo: np.ndarray,
              workspace_hi: np.ndarray) -> tuple[str, str, str]:
    """(worldbody fragment, actuator fragment, sensor fragment) for the tool robot."""
    lo, hi = workspace_lo, workspace_hi
    # Joint ranges a bit wider than the workspace box: the box is enforced by clipping targets.
    margin = np.array([0.05, 0.05, 0.05, 0.3, 0.3, 0.3])
    rlo, rhi = lo - margin, hi + margin
    axes = ["1 0 0", "0 1 0", "0 0 1"] * 2
    kinds = ["slide"] * 3 + ["hinge"] * 3
    joints = "\n".join(
        f'      <joint name="{n}" type="{k}" axis="{a}" limited="true" range="{rlo[i]:.4f} {rhi[i]:.4f}" '
        f'armature="{0.05 if k == "slide" else 0.002}" damping="0"/>'
        for i, (n, k, a) in enumerate(zip(JOINTS, kinds, axes)))
    cam_pos = " ".join(f"{v:g}" for v in tool.wrist_camera_pos)
    cam_ax = " ".join(f"{v:g}" for v in tool.wrist_camera_xyaxes)
    body = f"""
    <body name="wrist" pos="0 0 0" gravcomp="1">
{joints}
      <inertial pos="0 0 0" mass="0.6" diaginertia="0.002 0.002 0.002"/>
      <geom name="flange" type="cylinder" size="0.025 0.012" pos="0 0 0.02" rgba="0.8 0.8 0.82 1" contype="0" conaffinity="0"/>
      <body name="tool" pos="0 0 0" gravcomp="1">
        <site name="ft_site" pos="0 0 0" size="0.005"/>
        <camera name="wrist" pos="{cam_pos}" xyaxes="{cam_ax}" fovy="75"/>
{tool.geoms_xml}
      </body>
    </body>"""
    g = gains
    acts = []
    for i, n in enumerate(JOINTS):
        kp, kv = (g.kp_trans_n_per_m, g.kv_trans_ns_per_m) if i < 3 else (g.kp_rot_nm_per_rad, g.kv_rot_nms_per_rad)
        acts.append(f'    <position name="act_{n}" joint="{n}" kp="{kp}" kv="{kv}" ctrllimited="true" '
                    f'ctrlrange="{rlo[i]:.4f} {rhi[i]:.4f}"/>')
    sensors = '    <force name="ft_force" site="ft_site"/>\n    <torque name="ft_torque" site="ft_site"/>'
    return body, "\n".join(acts), sensors
