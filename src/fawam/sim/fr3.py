"""The robot of suite v1: a Franka Research 3 arm holding the tool behind a wrist F/T sensor.

Seven revolute joints with the FR3's published kinematics, inertia, joint limits, torque limits,
rotor armature and joint friction; the F/T sensor on the flange; the task's tool below the sensor.
The arm is drawn with capsules (visual only: the tool's geoms are the robot's only contacts).

The controller is the one a user runs on a real FR3 (libfranka's Cartesian impedance example,
torque mode), evaluated at the physics rate (480 Hz here; the FR3 runs 1 kHz):

    tau = J^T (K e - D v) + N (k_ns (q_rest - q) - d_ns qd) + c(q, qd) + g_nominal(q)

e is the wrist pose error (position, and the small-angle rotation vector of R_target R^T), v the
wrist twist, N the dynamically inconsistent nullspace projector I - J^T (J J^T)^-1 J. The robot's
own gravity and Coriolis compensation knows only the nominal model and the *configured* payload:
a tool heavier than configured sags onto the surface by the difference's weight. Joint friction is
not compensated (a real FR3 does not): Coulomb friction with stiction (MuJoCo's `frictionloss`, a
friction constraint that holds the joint until the breakaway torque) plus viscous damping. Torques
are clipped to the joint torque limits.

Sources of every number (all are the FR3's unless said):

| what | values | source (licence) |
|---|---|---|
| kinematics: link frames (pos, quat), joint axes, joint ranges | `LINKS` | MuJoCo Menagerie `franka_fr3/fr3.xml` as shipped by franky-sim 1.0.4 (`franky_sim/assets/fr3.xml`, NOTICE: Google DeepMind, Franka Robotics GmbH), Apache-2.0; the same as Franka's datasheet (d1 0.333, d3 0.316, a4 0.0825, d5 0.384, a7 0.088, flange 0.107 m) |
| link masses, centres of mass, inertia (principal, with frame quat) | `LINKS` | the same file (its values come from Franka's `franka_description`, Apache-2.0) |
| joint torque limits | 87 Nm (joints 1-4), 12 Nm (5-7) | the same file (`actuatorfrcrange`); Franka's datasheet |
| rotor armature | 0.195 kg m^2 (1-4), 0.074 (5-7) | the same file |
| Coulomb / stiction torque | 1.137 Nm (1-4), 0.763, 0.44, 0.248 Nm (5-7) | the same file (`frictionloss`) |
| viscous friction | 0.21 Nm s/rad | the same file (`damping`) |
| friction spread (variation) | x0.5..x1.5 per joint | Gaz et al., RA-L 2019, identify the Panda's saturation friction phi_1 = 0.546, 0.872, 0.641, 1.279, 0.839, 0.303, 0.565 Nm: 0.48-2.3 x the values above, joint by joint; friction also changes with temperature and wear |
| F/T sensor | 92 g, 45 mm diameter, 15.7 mm thick | ATI Mini45 datasheet |
| impedance K, D | `fawam.sim.robot.ImpedanceGains` | the suite's (600 N/m, 30 Nm/rad), as v0 |
| nullspace stiffness / damping | 10 Nm/rad, 2 sqrt(10) Nm s/rad | libfranka's `cartesian_impedance_control` example uses 20 / 2 sqrt(20); halved to leave the task space the authority it has in v0 |

The base stands on the floor (z = -0.3 m) 0.42 m behind the scene origin: every task's home pose
is then close to the FR3's "ready" posture, and its workspace is inside the arm's reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.linalg import lapack
from scipy.spatial.transform import Rotation

from fawam.sim.robot import ImpedanceGains, ToolSpec
from fawam.suite import rotation_matrix

ARM_JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))
BASE_POS = np.array([-0.42, 0.0, -0.3])
FLANGE_M = 0.107                     # link 7 origin to the flange face
SENSOR_THICKNESS_M = 0.0157          # ATI Mini45
SENSOR_MASS_KG = 0.092
# The wrist (the F/T sensor's measuring face, the suite's wrist pose) on the flange, as a pose
# [x, y, z, rx, ry, rz] (fawam.suite's convention): the sensor's thickness out along the flange's
# z, half a turn about x (the tool hangs along the wrist's -z, as in v0) and an eighth of a turn
# about z (in the ready posture the wrist axes are the world's). The Franka adapter's default too
# (fawam.robots.franka.config), so simulation and robot share one convention.
FLANGE_TO_WRIST = (0.0, 0.0, SENSOR_THICKNESS_M, math.pi, 0.0, math.pi / 4)
TORQUE_LIMIT_NM = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
ARMATURE = np.array([0.195, 0.195, 0.195, 0.195, 0.074, 0.074, 0.074])
FRICTION_NM = np.array([1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248])
VISCOUS_NMS_PER_RAD = 0.21
NULLSPACE_STIFFNESS = 10.0
# The tool sits on a compliant pad below the sensor (a felt eraser, a sponge, a rubber finger tip;
# SPEC: the arm's tool needs one or the contact chatters): a slide along the tool axis, 1e4 N/m
# (a millimetre per 10 N), damped near critically for the 0.15 kg tool. Without it the arm's
# effective mass at the wrist (about 10 kg, armature included) meets a rigid board at 5 cm/s with
# over 60 N for a tick, where the floating tool's 0.8 kg did not.
PAD_STIFFNESS_N_PER_M = 1.0e4
PAD_DAMPING_NS_PER_M = 60.0
# The FR3's "ready" posture (libfranka's examples): the nullspace rests here and IK starts here.
READY_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclass(frozen=True)
class Link:
    name: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]        # (w, x, y, z), unnormalised as in the source
    com: tuple[float, float, float]
    inertia_quat: tuple[float, float, float, float]
    mass: float
    diaginertia: tuple[float, float, float]
    range_rad: tuple[float, float]
    visual_to: tuple[float, float, float]          # a capsule from the link origin to here (drawing only)
    radius: float


LINKS = (
    Link("fr3_link1", (0, 0, 0.333), (1, 0, 0, 0), (4.128e-07, -0.0181251, -0.0386036),
         (0.998098, -0.0605364, 0.00380499, 0.0110109), 2.92747, (0.0239286, 0.0227246, 0.00610634),
         (-2.7437, 2.7437), (0, 0, -0.19), 0.06),
    Link("fr3_link2", (0, 0, 0), (1, -1, 0, 0), (0.00318289, -0.0743222, 0.00881461),
         (0.502599, 0.584437, -0.465998, 0.434366), 2.93554, (0.0629567, 0.0411924, 0.0246371),
         (-1.7837, 1.7837), (0, -0.316, 0), 0.06),
    Link("fr3_link3", (0, -0.316, 0), (1, 1, 0, 0), (0.0407016, -0.00482006, -0.0289731),
         (0.921025, -0.244161, 0.155272, 0.260745), 2.2449, (0.0267409, 0.0189869, 0.0171587),
         (-2.9007, 2.9007), (0.0825, 0, 0), 0.055),
    Link("fr3_link4", (0.0825, 0, 0), (1, 1, 0, 0), (-0.0459101, 0.0630493, -0.00851879),
         (0.438018, 0.803311, 0.00937812, 0.403414), 2.6156, (0.05139, 0.0372717, 0.0160047),
         (-3.0421, -0.1518), (-0.0825, 0.384, 0), 0.055),
    Link("fr3_link5", (-0.0825, 0.384, 0), (1, -1, 0, 0), (-0.00160396, 0.0292536, -0.0972966),
         (0.919031, 0.125604, 0.0751531, -0.366003), 2.32712, (0.0579335, 0.0449144, 0.0130634),
         (-2.8065, 2.8065), (0, 0, -0.1), 0.05),
    Link("fr3_link6", (0, 0, 0), (1, 1, 0, 0), (0.0597131, -0.0410295, -0.0101693),
         (0.621301, 0.552665, 0.510011, 0.220081), 1.81704, (0.0175039, 0.0161123, 0.00193529),
         (0.5445, 4.5169), (0.088, 0, 0), 0.045),
    Link("fr3_link7", (0.088, 0, 0), (1, 1, 0, 0), (0.00452258, 0.00862619, -0.0161633),
         (0.727579, 0.0978688, -0.24906, 0.63168), 0.627143, (0.000223836, 0.000223642, 5.64132e-07),
         (-3.0159, 3.0159), (0, 0, FLANGE_M), 0.04),
)


def _f(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def fr3_xml(tool: ToolSpec) -> tuple[str, str, str]:
    """(worldbody fragment, actuator fragment, sensor fragment): the arm, sensor and tool, the
    wrist frame at FLANGE_TO_WRIST on the flange."""
    cam_pos, cam_ax = _f(tool.wrist_camera_pos), _f(tool.wrist_camera_xyaxes)
    wrist_pos = np.array([0.0, 0.0, FLANGE_M]) + np.array(FLANGE_TO_WRIST[:3])
    wrist_quat = Rotation.from_matrix(rotation_matrix(FLANGE_TO_WRIST[3:])).as_quat(scalar_first=True)
    inner = f"""
      <body name="wrist" pos="{_f(wrist_pos)}" quat="{_f(wrist_quat)}">
        <inertial pos="0 0 0.008" mass="{SENSOR_MASS_KG}" diaginertia="2.4e-5 2.4e-5 2.3e-5"/>
        <geom name="ft_sensor" type="cylinder" size="0.0225 0.0078" pos="0 0 0.0078" rgba="0.55 0.55 0.58 1" contype="0" conaffinity="0" mass="0"/>
        <camera name="wrist" pos="{cam_pos}" xyaxes="{cam_ax}" fovy="75"/>
        <body name="tool" pos="0 0 0">
          <site name="ft_site" pos="0 0 0" size="0.005"/>
          <body name="tool_pad" pos="0 0 0">
            <joint name="tool_pad" type="slide" axis="0 0 1" stiffness="{PAD_STIFFNESS_N_PER_M}" damping="{PAD_DAMPING_NS_PER_M}" range="-0.006 0.006" armature="0.01"/>
{tool.geoms_xml}
          </body>
        </body>
      </body>"""
    for i, link in reversed(list(enumerate(LINKS))):
        j = ARM_JOINTS[i]
        lo, hi = link.range_rad
        color = "0.92 0.92 0.93 1" if i % 2 == 0 else "0.25 0.25 0.27 1"
        inner = f"""
    <body name="{link.name}" pos="{_f(link.pos)}" quat="{_f(link.quat)}">
      <inertial pos="{_f(link.com)}" quat="{_f(link.inertia_quat)}" mass="{link.mass}" diaginertia="{_f(link.diaginertia)}"/>
      <joint name="{j}" type="hinge" axis="0 0 1" range="{lo} {hi}" armature="{ARMATURE[i]}" damping="{VISCOUS_NMS_PER_RAD}" frictionloss="{FRICTION_NM[i]}"/>
      <geom type="capsule" fromto="0 0 0 {_f(link.visual_to)}" size="{link.radius}" rgba="{color}" contype="0" conaffinity="0" mass="0"/>
{inner}
    </body>"""
    body = f"""
    <body name="fr3_link0" pos="{_f(BASE_POS)}">
      <geom type="cylinder" size="0.07 0.07" pos="0 0 0.07" rgba="0.92 0.92 0.93 1" contype="0" conaffinity="0"/>
{inner}
    </body>"""
    acts = "\n".join(f'    <motor name="tau_{j}" joint="{j}" ctrlrange="{-TORQUE_LIMIT_NM[i]} {TORQUE_LIMIT_NM[i]}"/>'
                     for i, j in enumerate(ARM_JOINTS))
    sensors = '    <force name="ft_force" site="ft_site"/>\n    <torque name="ft_torque" site="ft_site"/>'
    return body, acts, sensors


def rotation_error(m: np.ndarray) -> np.ndarray:
    """[3] rotation vector (angle x axis) of a rotation matrix `m` (R_target R^T), in closed form:
    evaluated every physics step, where scipy's general conversion costs more than the rest."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    x, y, z = 0.5 * (h - f), 0.5 * (c - g), 0.5 * (d - b)                    # sin(angle) x axis
    sin_a = math.sqrt(x * x + y * y + z * z)
    k = 1.0 if sin_a < 1e-9 else math.atan2(sin_a, 0.5 * (a + e + i - 1.0)) / sin_a
    return np.array([k * x, k * y, k * z])


def euler_xyz(r: np.ndarray) -> np.ndarray:
    """[3] hinge angles (rx, ry, rz) of R = Rx Ry Rz (fawam.suite's convention) in closed form."""
    return np.array([np.arctan2(-r[1, 2], r[2, 2]), np.arcsin(np.clip(r[0, 2], -1.0, 1.0)),
                     np.arctan2(-r[0, 1], r[0, 0])])


class CartesianImpedance:
    """The FR3's Cartesian impedance realised as joint torques, evaluated once per physics step."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, gains: ImpedanceGains):
        self.model, self.data = model, data
        joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ARM_JOINTS]
        self.qadr, self.dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
        if not (np.all(np.diff(self.qadr) == 1) and np.all(np.diff(self.dadr) == 1)):
            raise ValueError("FR3: the arm's joints must be consecutive in the model")
        self._q, self._dof = slice(self.qadr[0], self.qadr[0] + 7), slice(self.dadr[0], self.dadr[0] + 7)
        act = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"tau_{j}") for j in ARM_JOINTS]
        self._act = slice(act[0], act[0] + 7)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ft_site")
        self.tool_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tool")
        self.K = np.array([gains.kp_trans_n_per_m] * 3 + [gains.kp_rot_nm_per_rad] * 3)
        self.D = np.array([gains.kv_trans_ns_per_m] * 3 + [gains.kv_rot_nms_per_rad] * 3)
        self.k_ns, self.d_ns = NULLSPACE_STIFFNESS, 2.0 * np.sqrt(NULLSPACE_STIFFNESS)
        self.q_rest = READY_Q.copy()
        self.payload_error_kg = 0.0    # real tool mass - configured payload
        self._jac = np.zeros((6, model.nv))      # rows: translational, rotational
        self._jcom = np.zeros((3, model.nv))
        self._eps = 1e-6 * np.eye(6)
        self._pose = None
        self.set_target(np.zeros(6))

    def set_target(self, pose: np.ndarray) -> None:
        pose = np.asarray(pose, dtype=np.float64)
        if self._pose is not None and np.array_equal(pose, self._pose):
            return
        self._pose = pose.copy()
        self.target_pos = pose[:3].copy()
        self.target_rot = rotation_matrix(pose[3:])

    def torques(self) -> np.ndarray:
        """[7] joint torques for the state now (after mj_step1: kinematics, velocities, bias)."""
        m, d = self.model, self.data
        jac = self._jac
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], self.site)
        J = jac[:, self._dof]                                                     # [6, 7]
        qd = d.qvel[self._dof]
        e = np.empty(6)
        e[:3] = self.target_pos - d.site_xpos[self.site]
        e[3:] = rotation_error(self.target_rot @ d.site_xmat[self.site].reshape(3, 3).T)
        tau = J.T @ (self.K * e - self.D * (J @ qd))
        # Nullspace posture, projected by N = I - J^T (J J^T)^-1 J so that it does not move the wrist.
        v = self.k_ns * (self.q_rest - d.qpos[self._q]) - self.d_ns * qd
        tau += v - J.T @ lapack.dposv(J @ J.T + self._eps, J @ v)[1]          # (J J^T) SPD: Cholesky
        # Compensation from the nominal model with the configured payload.
        tau += d.qfrc_bias[self._dof]
        if self.payload_error_kg != 0.0:
            mujoco.mj_jac(m, d, self._jcom, None, d.subtree_com[self.tool_body], self.tool_body)
            tau -= self._jcom[2, self._dof] * (self.payload_error_kg * 9.81)
        return np.minimum(np.maximum(tau, -TORQUE_LIMIT_NM), TORQUE_LIMIT_NM)

    def apply(self) -> None:
        self.data.ctrl[self._act] = self.torques()


def solve_ik(model: mujoco.MjModel, pose: np.ndarray, q0: np.ndarray = READY_Q, iters: int = 1000) -> np.ndarray:
    """[7] joint angles that put the wrist at `pose` (damped least squares from `q0`, the
    posture kept in the nullspace). Raises if the pose is out of reach."""
    d = mujoco.MjData(model)
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ARM_JOINTS]
    qadr, dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ft_site")
    lo, hi = model.jnt_range[joints, 0], model.jnt_range[joints, 1]
    target_pos, target_rot = np.asarray(pose[:3], dtype=np.float64), rotation_matrix(pose[3:])
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    q = np.asarray(q0, dtype=np.float64).copy()
    for _ in range(iters):
        d.qpos[qadr] = q
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        e = np.concatenate([target_pos - d.site_xpos[site],
                            rotation_error(target_rot @ d.site_xmat[site].reshape(3, 3).T)])
        if np.linalg.norm(e[:3]) < 1e-5 and np.linalg.norm(e[3:]) < 1e-4:
            return q
        mujoco.mj_jacSite(model, d, jacp, jacr, site)
        J = np.vstack([jacp[:, dadr], jacr[:, dadr]])
        JJt = J @ J.T + 1e-6 * np.eye(6)
        dq = J.T @ np.linalg.solve(JJt, e)
        N = np.eye(7) - J.T @ np.linalg.solve(JJt, J)
        q = np.clip(q + dq + 0.05 * N @ (q0 - q), lo, hi)
    raise ValueError(f"FR3: no joint configuration reaches the wrist pose {np.round(pose, 4).tolist()} "
                     f"(residual {np.linalg.norm(e[:3]) * 1000:.1f} mm, {np.linalg.norm(e[3:]):.3f} rad)")


class FR3Arm:
    """Suite v1's robot in a compiled model: the FR3 under `CartesianImpedance`, with the episode's
    hidden cell variation applied. The interface of `fawam.sim.robot.FloatingTool`."""

    suite_version = "v1"
    # The experts' force loop (fawam.sim.experts), a third of the floating tool's: the arm (about
    # 10 kg at the wrist, joint friction, the pad) answers a new target over a tenth of a second,
    # and v0's 1.2 per 30 Hz step rings it into over-force.
    expert_force_loop_gain = 0.4
    # What varies between real cells and episodes and no camera sees, drawn per episode.
    # Pre-registered with their sources before any learned policy trained on v1 (docs/suite_v1.md):
    #   payload_error_kg  the tool's real mass minus the payload configured in the robot: the F/T
    #                     sensor with its adapter plates (ATI Mini45 92 g + about 50 g of plates)
    #                     left out of the configured load, or a cable and clamp counted into it
    #   grip_offset_m     the tool seated further out (+) or in (-) along its axis than nominal: a
    #                     tool clamped in fingers or a quick-change holder seats within about a
    #                     centimetre (issue 19 measured v0 with +-12 mm)
    #   friction_scale_i  joint i's Coulomb/stiction torque over FRICTION_NM (Gaz et al.'s
    #                     identified Panda friction is 0.48-2.3x it, joint by joint)
    hidden_ranges: dict[str, tuple[float, float]] = {
        "payload_error_kg": (-0.15, 0.15),
        "grip_offset_m": (-0.012, 0.012),
        **{f"friction_scale_{i}": (0.5, 1.5) for i in range(1, 8)},
    }

    @staticmethod
    def xml(tool: ToolSpec, gains: ImpedanceGains, workspace_lo, workspace_hi) -> tuple[str, str, str]:
        return fr3_xml(tool)

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, gains: ImpedanceGains, home_pose: np.ndarray):
        self.model, self.data = model, data
        self.controller = c = CartesianImpedance(model, data, gains)
        c.q_rest = self.q_home = solve_ik(model, home_pose)
        self.site, self.tool_body = c.site, c.tool_body
        self._nominal_friction = model.dof_frictionloss[c.dadr].copy()
        # The grip offset moves the tool body and the sensor site per episode: MuJoCo skips the
        # pose of a body or site compiled as coincident with its parent, so mark both as not.
        model.body_sameframe[self.tool_body] = 0
        model.site_sameframe[self.site] = 0
        self.grip_offset_m = 0.0
        self.pad_stiffness_n_per_m = PAD_STIFFNESS_N_PER_M
        self._twist = np.zeros(6)

    def reset(self, home_pose: np.ndarray, hidden: dict[str, float]) -> None:
        """Apply the episode's hidden variation and place the arm at its home posture holding
        `home_pose` (after mj_resetData)."""
        m, c = self.model, self.controller
        scale = np.array([hidden[f"friction_scale_{i}"] for i in range(1, 8)])
        m.dof_frictionloss[c.dadr] = self._nominal_friction * scale
        c.payload_error_kg = hidden["payload_error_kg"]
        self.grip_offset_m = hidden["grip_offset_m"]
        m.body_pos[self.tool_body] = [0.0, 0.0, -self.grip_offset_m]
        m.site_pos[self.site] = [0.0, 0.0, self.grip_offset_m]     # the sensor face stays on the flange
        self.data.qpos[c.qadr] = self.q_home
        c.set_target(home_pose)

    def command(self, target_pose: np.ndarray) -> None:
        self.controller.set_target(target_pose)

    def held_target(self) -> np.ndarray:
        c = self.controller
        return np.concatenate([c.target_pos, euler_xyz(c.target_rot)])

    def physics(self, nstep: int) -> None:
        """`nstep` physics steps, the torque controller evaluated before each."""
        m, d, c = self.model, self.data, self.controller
        for _ in range(nstep):
            mujoco.mj_step1(m, d)
            c.apply()
            mujoco.mj_step2(m, d)

    def pose(self) -> np.ndarray:
        return np.concatenate([self.data.site_xpos[self.site], euler_xyz(self.data.site_xmat[self.site].reshape(3, 3))])

    def velocity(self) -> np.ndarray:
        """[6] linear velocity (world, m/s) and the rates of the XYZ hinge angles (rad/s), the
        floating tool's joint velocities."""
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.site, self._twist, 0)
        rx, ry = euler_xyz(self.data.site_xmat[self.site].reshape(3, 3))[:2]
        # omega = rx' e_x + ry' Rx e_y + rz' Rx Ry e_z (world frame), solved for the rates.
        E = np.array([[1.0, 0.0, np.sin(ry)],
                      [0.0, np.cos(rx), -np.sin(rx) * np.cos(ry)],
                      [0.0, np.sin(rx), np.cos(rx) * np.cos(ry)]])
        return np.concatenate([self._twist[3:], np.linalg.solve(E, self._twist[:3])])
