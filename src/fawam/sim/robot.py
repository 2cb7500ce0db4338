"""The robot of suite v0: a floating 6-DoF tool under an ideal Cartesian impedance controller.

Three slide joints and three hinge joints carry a tool body; the F/T sensor site sits at the
wrist (the joint-chain origin), the tool hangs below it. The chain origin is the world origin,
so the joint positions *are* the wrist pose: position in metres and XYZ hinge angles in
radians (R = Rx(rx) Ry(ry) Rz(rz), fawam.suite.rotation_matrix). A Franka in Cartesian
impedance mode with a configured load is modelled by MuJoCo position actuators (stiffness kp,
damping kv, integrated implicitly) plus gravity compensation of every robot body: the
controller cancels the weight in joint space, so the wrist sensor still reads the tool's
weight, as a real sensor does. The rates (480 Hz physics, 120 Hz wrench, 30 Hz control) are
fawam.suite's.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

JOINTS = ("tool_x", "tool_y", "tool_z", "tool_rx", "tool_ry", "tool_rz")


@dataclass(frozen=True)
class ImpedanceGains:
    """Cartesian impedance of the wrist (per axis), as set on a Franka.

    The translational stiffness is a compliant contact-task setting (600 N/m; Franka's own
    Cartesian impedance example uses 200 N/m, stiff position-like settings 2000-3000 N/m): a
    millimetre of pressing depth is 0.6 N, so a policy's centimetre-scale pose errors stay
    within the tasks' force bands for longer. The damping keeps the ratio of the earlier
    2000 N/m / 90 Ns/m setting (about 1.1 of critical for the 0.8 kg wrist and tool).
    """

    kp_trans_n_per_m: float = 600.0
    kv_trans_ns_per_m: float = 49.0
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


def lookat_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> str:
    """MuJoCo camera `xyaxes` for a camera at `pos` looking at `target`."""
    pos, target, up = map(np.asarray, (pos, target, up))
    fwd = target - pos
    fwd = fwd / np.linalg.norm(fwd)
    x = np.cross(fwd, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(x, fwd)
    return " ".join(f"{v:.5f}" for v in np.concatenate([x, y]))


class FloatingTool:
    """Suite v0's robot in a compiled model: the joint positions are the wrist pose, the position
    actuators' targets the held target pose. The interface every suite robot has (fawam.sim.env):
    `xml`, `reset`, `command`, `held_target`, `physics`, `pose`, `velocity`, `hidden_ranges`,
    `grip_offset_m`."""

    suite_version = "v0"
    hidden_ranges: dict[str, tuple[float, float]] = {}   # an ideal tool: nothing hidden varies
    grip_offset_m = 0.0
    pad_stiffness_n_per_m = float("inf")                 # the tool is rigid
    expert_force_loop_gain = 1.2   # the experts' force loop (fawam.sim.experts): the tool answers in a step

    @staticmethod
    def xml(tool: ToolSpec, gains: ImpedanceGains, workspace_lo, workspace_hi) -> tuple[str, str, str]:
        return robot_xml(tool, gains, workspace_lo, workspace_hi)

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, gains: ImpedanceGains, home_pose: np.ndarray):
        self.model, self.data = model, data
        joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in JOINTS]
        self._qpos, self._dof = model.jnt_qposadr[joints], model.jnt_dofadr[joints]

    def reset(self, home_pose: np.ndarray, hidden: dict[str, float]) -> None:
        """Place the tool at `home_pose` holding it (after mj_resetData)."""
        self.data.qpos[self._qpos] = home_pose
        self.data.ctrl[:] = home_pose

    def command(self, target_pose: np.ndarray) -> None:
        self.data.ctrl[:] = target_pose

    def held_target(self) -> np.ndarray:
        return self.data.ctrl[:6].astype(np.float64).copy()

    def physics(self, nstep: int) -> None:
        mujoco.mj_step(self.model, self.data, nstep=nstep)

    def pose(self) -> np.ndarray:
        return self.data.qpos[self._qpos].copy()

    def velocity(self) -> np.ndarray:
        return self.data.qvel[self._dof].copy()
