"""Pivot Box: push a heavy box against a stop on the table and pivot it upright about its
bottom edge.

Geometry: a sand-filled box (free body, 1.8 kg, 12 x 10 x 7 cm, some internal damping for the
sand) lies flat on a table, its long side along x. A low stop (a 5 mm strip across y) sits on
the -x side. The tool is a finger: a horizontal capsule (radius 1 cm) along y, 7 cm below the
wrist. The finger pushes the box's +x end face 6.5 cm above the table, slides the box to the
stop until its -x bottom edge (the pivot edge) rests against it, then keeps pushing the end
face while following its arc about the pivot edge: the box pivots up (about the strip's top
corner), passes its balance angle (about 65 degrees) and drops onto its -x end face, standing
upright, tilted ~5 degrees by the strip under it. Finger-box, finger-table, finger-stop,
box-table and box-stop contacts are explicit pairs; every geom has contype = conaffinity = 0.

Variation (seeded, uniform): the stop's x position (+-2 cm), the box's gap to the stop
(0.5-3 cm) and its lateral position (+-2 cm).

Success, fixed up front: the box stands upright on its own for 0.3 s without a break:
  - its long axis within 10 degrees of vertical,
  - its pivot edge within 1.5 cm of the stop (it pivoted there, it did not slide away),
  - its angular speed below 0.3 rad/s, roll below 20 degrees, finger-box force below 1 N.
Failures (checked at the 120 Hz wrench rate):
  toppled       the long axis more than 25 degrees past vertical (over the far side), lying on
                its back, or the box rolled (or, lying, yawed) more than 20 degrees
  lost_contact  the box fell back (rose past 20 degrees, then lay within 5 degrees of flat),
                or its pivot edge left the stop by more than 2 cm after reaching it, or the
                base rule (no finger contact for 2 s after the first)
  jammed        the finger-box normal force above 17 N for 0.3 s: the finger pushes too low on
                the end face (or too deep) and crushes the box into the stop instead of turning
                it (pivoting needs about 15 N at the planned height)
  over_force    base rule (60 N)
Why contact matters (measured with the open-loop expert and one error at a time): the finger
drives the box through the wrist impedance; the box turns as soon as the push exceeds what
gravity needs, so a depth error shows up as where the finger sits on the end face. With a
2000 N/m impedance (where these were measured; 600 N/m now, see fawam.sim.robot), pushing
from 4.5 mm too far out, or 4.5 mm too high (finger over the top corner), the finger slides
off the face and the box falls back; from 4.5 mm too deep, or 7.5 mm too low, the push exceeds
17 N for 0.3 s (jammed). The force-regulated expert: see PivotBoxExpert.
Perturbation: at a seeded time (1.5-4 s) a hand shoves the box sideways by about 2-3 cm: a stiff
spring-damper on the box (xfrc_applied) pulls it along a smooth 0.5 s path, then lets go.
"""

from __future__ import annotations

import numpy as np

from fawam.sim.env import ContactTaskEnv
from fawam.sim.experts import Expert, measured_force_world, per_step, settled_near
from fawam.sim.robot import ToolSpec
from fawam.suite import CONTROL_HZ, WRENCH_HZ

# The finger's push height on the end face matters until the box has turned this far; past it
# the finger rolls down the face as the box turns (the privileged expert's sits 3 mm low at 8-18
# degrees and succeeds), so the place is no longer judged.
PLACE_UNTIL_RAD = np.deg2rad(5.0)
AT_FACE_M = 0.01                      # the finger this near the end face (or nearer) is at it
BOX_HALF = (0.06, 0.05, 0.035)      # lying: length along x, depth along y, thickness along z
BOX_MASS_KG = 1.8
BOX_DAMPING = 0.02                  # the sand inside dissipates: N s/m and N m s/rad on the free joint
STOP_HALF = (0.004, 0.12, 0.0025)   # the stop strip; its +x face is at stop_x
TABLE_HALF = (0.25, 0.15, 0.02)
FINGER_RADIUS_M = 0.01
FINGER_HALF_LEN_M = 0.035
FINGER_DROP_M = 0.07                # finger axis below the wrist
BOX_RGBA = np.array([0.8, 0.65, 0.4, 1.0])
MARK_LYING_RGBA = np.array([0.85, 0.15, 0.1, 1.0])
MARK_UPRIGHT_RGBA = np.array([0.1, 0.75, 0.2, 1.0])


def rot_xz(theta: float, p: np.ndarray) -> np.ndarray:
    """Rotate an (x, z) vector by theta in the x-z plane (positive lifts +x toward +z)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


class PivotBoxEnv(ContactTaskEnv):
    # The finger must stay within ~5 mm of its planned height on the end face: 4 mm of injected
    # drift fails 6 of 8 force-feedback demonstrations, 2 mm 2 of 8 (noisy_force, seeds 0-7).
    action_noise_scale = 1.0 / 3.0
    task_name = "pivot_box"
    instruction = "push the box against the stop and pivot it upright"
    variation_ranges = {"stop_x_m": (-0.02, 0.02), "gap_m": (0.005, 0.03), "box_y_m": (-0.02, 0.02)}
    # A negative gap puts the box inside the stop; past these the box (or the 3 cm shove) leaves
    # the table or the stop's span: stop_x + gap + box length <= 24 cm, |box_y| + 5 + 3 cm <= 12 cm.
    variation_limits = {"stop_x_m": (-0.1, 0.06), "gap_m": (0.0, 0.06), "box_y_m": (-0.04, 0.04)}
    perturbation_time_range_s = (1.5, 4.0)
    perturbation_duration_s = 0.5
    shove_kp_n_per_m = 3000.0
    shove_kv_ns_per_m = 80.0
    shove_max_n = 40.0
    max_force_n = 60.0
    jam_force_n = 17.0
    jam_time_s = 0.3
    upright_tol_rad = np.deg2rad(10.0)
    topple_rad = np.deg2rad(90.0 + 25.0)
    tilt_fail_rad = np.deg2rad(20.0)
    fell_back_rise_rad = np.deg2rad(20.0)
    fell_back_flat_rad = np.deg2rad(5.0)
    pivot_tol_m = 0.015
    slid_away_m = 0.02
    still_rad_s = 0.3
    released_n = 1.0
    hold_s = 0.3
    workspace_lo = np.array([-0.2, -0.15, 0.03, -0.5, -0.5, -0.5])
    workspace_hi = np.array([0.3, 0.15, 0.35, 0.5, 0.5, 0.5])
    home_pose = np.array([0.17, 0.0, 0.2, 0.0, 0.0, 0.0])
    scene_center = np.array([0.03, 0.0, 0.05])
    tool = ToolSpec(
        geoms_xml=f"""
        <geom name="rod" type="capsule" size="0.006 {FINGER_DROP_M / 2:.4f}" pos="0 0 -{FINGER_DROP_M / 2:.4f}" rgba="0.75 0.2 0.15 1" contype="0" conaffinity="0" mass="0.05"/>
        <geom name="finger" type="capsule" size="{FINGER_RADIUS_M} {FINGER_HALF_LEN_M}" pos="0 0 -{FINGER_DROP_M}" euler="1.5708 0 0" rgba="0.2 0.2 0.25 1" mass="0.05" contype="0" conaffinity="0"/>""",
        contact_geoms=("finger",),
        wrist_camera_pos=(0.10, 0.0, -0.005),
        wrist_camera_xyaxes=(0, 1, 0, -0.55, 0, 0.835),
    )

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        m = self.model
        self._box_body = self.body_id("box")
        self._box_geom = np.array([self.geom_id("box")])
        self._mark_geom = self.geom_id("mark")
        jnt = m.body_jntadr[self._box_body]
        self._box_qpos, self._box_dof = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
        self._stop_mocap = m.body_mocapid[self.body_id("stop")]

    def scene_xml(self) -> str:
        bx, by, bz = BOX_HALF
        sx, sy, sz = STOP_HALF
        tx, ty, tz = TABLE_HALF
        legs = "\n".join(
            f'    <geom type="box" size="0.012 0.012 0.13" pos="{ix * (tx - 0.02)} {iy * (ty - 0.02)} {-2 * tz - 0.13}" '
            f'rgba="0.4 0.3 0.22 1" contype="0" conaffinity="0"/>' for ix in (-1, 1) for iy in (-1, 1))
        rgba = " ".join(map(str, BOX_RGBA))
        mark = " ".join(map(str, MARK_LYING_RGBA))
        return f"""
    <geom name="table" type="box" size="{tx} {ty} {tz}" pos="0 0 -{tz}" rgba="0.6 0.5 0.38 1" contype="0" conaffinity="0"/>
{legs}
    <body name="stop" mocap="true" pos="0 0 0">
      <geom name="stop" type="box" size="{sx} {sy} {sz}" pos="-{sx} 0 {sz}" rgba="0.25 0.25 0.3 1" contype="0" conaffinity="0"/>
    </body>
    <body name="box" pos="0.1 0 {bz}">
      <joint name="box" type="free" damping="{BOX_DAMPING}"/>
      <geom name="box" type="box" size="{bx} {by} {bz}" mass="{BOX_MASS_KG}" rgba="{rgba}" contype="0" conaffinity="0"/>
      <geom name="mark" type="box" size="{bx * 0.7:.4f} {by * 0.6:.4f} 0.0008" pos="0 0 {bz:.4f}" rgba="{mark}" contype="0" conaffinity="0" mass="0.001"/>
      <geom name="edge" type="box" size="0.003 {by:.4f} 0.003" pos="-{bx - 0.003:.4f} 0 -{bz - 0.003:.4f}" rgba="0.15 0.15 0.6 1" contype="0" conaffinity="0" mass="0.001"/>
    </body>"""

    def contact_xml(self) -> str:
        fric = 'condim="3" solref="0.01 1" solreffriction="0.2 1"'
        return f"""
    <pair geom1="finger" geom2="box" friction="0.4 0.4 0.005 0.0001 0.0001" {fric}/>
    <pair geom1="finger" geom2="table" friction="0.4 0.4 0.005 0.0001 0.0001" {fric}/>
    <pair geom1="finger" geom2="stop" friction="0.4 0.4 0.005 0.0001 0.0001" {fric}/>
    <pair geom1="box" geom2="table" friction="0.5 0.5 0.005 0.0001 0.0001" condim="3" solref="0.01 1"/>
    <pair geom1="box" geom2="stop" friction="0.6 0.6 0.005 0.0001 0.0001" condim="3" solref="0.01 1"/>"""

    # ---- variation and perturbation ---------------------------------------------------------
    def sample_perturbation(self, rng):
        sign = rng.choice([-1.0, 1.0])
        return {"shift_y_m": float(sign * rng.uniform(0.02, 0.03))}

    def reset_task(self, variation):
        v = variation
        self.stop_x = v["stop_x_m"]
        self.data.mocap_pos[self._stop_mocap] = [self.stop_x, 0.0, 0.0]
        a = self._box_qpos
        self.data.qpos[a:a + 3] = [self.stop_x + v["gap_m"] + BOX_HALF[0], v["box_y_m"], BOX_HALF[2] - 1e-4]
        self.data.qpos[a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]
        self.data.qvel[self._box_dof:self._box_dof + 6] = 0.0
        self.data.xfrc_applied[self._box_body] = 0.0
        self.model.geom_rgba[self._mark_geom] = MARK_LYING_RGBA
        self._max_angle, self._hold_s, self._reached_stop, self._edge_gap, self._shove_from_y = 0.0, 0.0, False, 0.0, None

    def apply_perturbation(self, frac):
        # A hand shoves the box sideways: a stiff spring-damper (xfrc_applied at its centre of
        # mass) pulls it along a smooth 2-3 cm path, then lets go. Friction stops it there.
        d = self.data
        if self._shove_from_y is None:
            self._shove_from_y = float(d.xpos[self._box_body][1])
        if frac >= 1.0:
            d.xfrc_applied[self._box_body] = 0.0
            return
        s = frac * frac * (3.0 - 2.0 * frac)
        y_goal = self._shove_from_y + s * self.perturbation["shift_y_m"]
        v_y = d.qvel[self._box_dof + 1]
        f = self.shove_kp_n_per_m * (y_goal - d.xpos[self._box_body][1]) - self.shove_kv_ns_per_m * v_y
        d.xfrc_applied[self._box_body, 1] = float(np.clip(f, -self.shove_max_n, self.shove_max_n))

    # ---- task physics ----------------------------------------------------------------------
    def box_rotation(self) -> np.ndarray:
        return self.data.xmat[self._box_body].reshape(3, 3)

    def box_angle(self) -> float:
        """Pivot angle: 0 lying flat, pi/2 upright (the box's long axis vertical)."""
        R = self.box_rotation()
        return float(np.arctan2(R[2, 0], R[0, 0]))

    def pivot_edge(self) -> np.ndarray:
        """Centre of the box's pivot edge (its -x bottom edge when lying), world frame."""
        return self.data.xpos[self._box_body] + self.box_rotation() @ np.array([-BOX_HALF[0], 0.0, -BOX_HALF[2]])

    def task_tick(self, contact_n):
        dt = 1.0 / WRENCH_HZ
        angle = self.box_angle()
        self._max_angle = max(self._max_angle, angle)
        frac = float(np.clip(angle / (np.pi / 2), 0.0, 1.0))
        self.model.geom_rgba[self._mark_geom] = (1 - frac) * MARK_LYING_RGBA + frac * MARK_UPRIGHT_RGBA
        box_n, _ = self.contact_force(self._box_geom)
        self.track_jam(box_n)
        edge_gap = self.pivot_edge()[0] - self.stop_x
        self._reached_stop |= edge_gap < 0.004
        R = self.box_rotation()
        omega = np.linalg.norm(self.data.qvel[self._box_dof + 3:self._box_dof + 6])
        ok = (abs(angle - np.pi / 2) <= self.upright_tol_rad and abs(edge_gap) <= self.pivot_tol_m
              and omega < self.still_rad_s and box_n < self.released_n and abs(R[2, 1]) < np.sin(self.tilt_fail_rad))
        self._hold_s = self._hold_s + dt if ok else 0.0
        self._edge_gap = edge_gap

    def progress(self):
        return float(np.clip(self.box_angle() / (np.pi / 2), 0.0, 1.0))

    def task_status(self):
        angle = self.box_angle()
        R = self.box_rotation()
        # arctan2 wraps past 180 degrees: a box lying on its back reads about -180.
        rolled = abs(R[2, 1]) > np.sin(self.tilt_fail_rad)
        yawed = angle < np.pi / 4 and abs(R[1, 0]) > np.sin(self.tilt_fail_rad)
        if angle > self.topple_rad or angle < -np.pi / 2 or rolled or yawed:
            return False, "toppled"
        if self._max_angle > self.fell_back_rise_rad and angle < self.fell_back_flat_rad:
            return False, "lost_contact"
        if self._reached_stop and abs(self._edge_gap) > self.slid_away_m:
            return False, "lost_contact"
        return self._hold_s >= self.hold_s, None

    def geometry(self):
        return {"stop_x_m": float(self.stop_x), "box_pos": self.data.xpos[self._box_body].copy(),
                "box_angle_rad": self.box_angle(), "box_half": np.array(BOX_HALF), "table_z_m": 0.0}

    # ---- the simulated operator's contact reference (fawam.sim.operator) ------------------------
    # The task's rules have no force band; the operator's follows the expert's plan: push 14 N
    # (sliding needs ~9 N, pivoting ~15 N, 17 N jams), ease to 6 N past ~48 degrees of the true
    # box angle (the expert's own angle estimate, read off its finger, lags the box by ~8 degrees:
    # it eases at its 40), and want no push at all past 60 degrees, where the box must drop over
    # on its own. The band's edges move with that easing, so that the privileged expert's nominal
    # episode is never abnormal for longer than a reaction time. While the box still lies and the
    # finger is over it (above its top face, or behind the end face's plane: a base touching the
    # box top), no push on the end face is wanted yet (lower edge 0): the approach, not lost contact.
    @property
    def force_band_n(self) -> tuple[float, float]:
        a = self.box_angle()
        if a < np.deg2rad(20.0) and not self._finger_at_face():
            return (0.0, 16.5)
        lo = 5.0 if a < np.deg2rad(40.0) else (2.0 if a < np.deg2rad(60.0) else 0.0)
        return lo, (16.5 if a < np.deg2rad(52.0) else 12.0)

    def _finger_before_face(self) -> bool:
        """Privileged: the finger is in front of the end face (not behind its plane by more than
        its radius, and below the box's top face), where a push on it is possible."""
        R = self.box_rotation()
        rel = self.tool_point_world([0.0, 0.0, -FINGER_DROP_M]) - self.data.xpos[self._box_body]
        return bool(rel @ R[:, 0] > BOX_HALF[0] - FINGER_RADIUS_M and rel @ R[:, 2] < BOX_HALF[2])

    def _finger_at_face(self) -> bool:
        """Privileged: before the end face, within AT_FACE_M of it (a contact farther out is the table)."""
        return self._finger_before_face() and self.contact_gap()[0] < AT_FACE_M

    @property
    def nominal_force_n(self) -> float:
        a = self.box_angle()
        return 14.0 if a < np.deg2rad(48.0) else (6.0 if a < np.deg2rad(60.0) else 0.0)

    def contact_gap(self) -> tuple[float, np.ndarray]:
        """Privileged: (distance of the finger from the box's pushed end face along its outward
        normal, < 0 pressed in; that normal, world)."""
        R = self.box_rotation()
        face = self.data.xpos[self._box_body] + R[:, 0] * BOX_HALF[0]
        finger = self.tool_point_world([0.0, 0.0, -FINGER_DROP_M])
        return float((finger - face) @ R[:, 0] - FINGER_RADIUS_M), R[:, 0].copy()

    def contact_place_error(self) -> tuple[float, np.ndarray]:
        """Privileged: (how far the finger sits above the planned push height on the end face, m;
        the face's upward direction, world). Pushing 4.5 mm too high slides over the top corner,
        7.5 mm too low jams; once the box turns (past 5 degrees) the finger rolls along the face
        by itself and the place no longer matters (0), nor does it before the finger is at the face."""
        R = self.box_rotation()
        finger = self.tool_point_world([0.0, 0.0, -FINGER_DROP_M])
        if self.box_angle() >= PLACE_UNTIL_RAD or not self._finger_at_face():
            return 0.0, R[:, 2].copy()      # turned, or not at the face yet (over the box, on the table)
        h = (finger - self.data.xpos[self._box_body]) @ R[:, 2]
        return float(h - (PivotBoxExpert.contact_height_m - BOX_HALF[2])), R[:, 2].copy()


class PivotBoxExpert(Expert):
    """Pushes the box's end face to the stop, then follows its arc about the pivot edge.

    The finger target lives in the pivot frame: pivot edge P (x, z), angle theta, and the finger
    centre at (L + r - depth, contact height) in the lying box's frame rotated by theta.
    With force feedback (privileged, noisy_force):
      - it first touches the table in front of the end face (on the way to it) to find its height;
        a box-top touch led learned bases along the top, not to the face (docs/results/pivot_anatomy),
      - the depth is an admittance on the measured force along the end-face normal,
      - when the box stops against the stop, the pivot edge is read off the finger's own pose,
      - the box angle is read off the finger pose too; theta never runs more than 8 degrees
        ahead of it and stops at the balance angle, where the gentle push tips the box over,
      - the force falling away past 50 degrees says the box dropped: the finger lifts off.
    Without it (noisy) the same plan runs on the camera estimate: the depth is the open-loop
    F_des / K, and the finger lifts off at the planned angle.
    """

    push_n = 15.0          # while sliding and pivoting
    gentle_n = 6.0         # near the balance angle, so the box does not gain speed
    gentle_from_rad = np.deg2rad(40.0)
    release_rad = np.deg2rad(70.0)   # open loop: where the plan expects the box to drop
    balance_rad = np.deg2rad(62.0)   # with feedback: stop following here, feel the drop
    contact_height_m = 0.065
    rate_rad_s = np.deg2rad(22.0)
    lead_max_rad = np.deg2rad(8.0)
    approach_speed_m_s = 0.12
    reapproach_speed_m_s = 0.2       # resumed: back at the face within the 2 s no-contact rule (measured, v1)
    push_speed_m_s = 0.06
    late_speed_m_s = 0.01
    clearance_m = 0.02
    touch_n, touch_speed_m_s = 2.0, 0.03
    touch_ahead_m = 0.035            # the table touch, this far in front of the finger at the face
    drop_from_rad = np.deg2rad(50.0)
    drop_n = 3.0           # past drop_from_rad, a normal force below this: the box has dropped
    stood_rad = np.deg2rad(75.0)     # resumed by the operator: the box seen this far up has stood
    resume_place_tol_m = 0.009       # resumed this far off height at the face: back off, come again (v1)

    def estimate(self, geo):
        est = dict(geo)
        est["stop_x_m"] = geo["stop_x_m"] + self.pos_noise()
        dz = self.pos_noise()   # the camera's box-top height error
        est["box_pos"] = geo["box_pos"] + np.array([self.pos_noise(), self.pos_noise(), dz])
        est["table_z_m"] = geo["table_z_m"] + dz
        return est

    def on_reset(self, obs):
        g = self.geo
        self.L = 2 * g["box_half"][0]
        self.r = FINGER_RADIUS_M
        self.y = float(g["box_pos"][1])
        self.pivot = np.array([g["stop_x_m"], g["table_z_m"]])   # (x, z) of the pivot edge
        face_x = g["box_pos"][0] + g["box_half"][0]
        self.start = np.array([face_x + self.r + self.clearance_m, g["table_z_m"] + self.contact_height_m])
        self.touch_x, self.table_z = face_x + self.r + self.touch_ahead_m, float(g["table_z_m"])
        self.target = obs["proprio"][:3].astype(np.float64).copy()
        self.phase = "approach" if self.cfg.force_feedback else "approach_face"
        self.theta = 0.0
        self.depth = -(self.start[0] - self.r - (self.pivot[0] + self.L))   # negative: short of the face
        self.still_t = 0.0
        self.height_trim = 0.0   # m along the end face, from the measured finger (see act)
        # Resumed by the recovery operator (a person watching), it sees the box: at the stop (the
        # finger's coming to rest says it late under an arm's stick-slip), standing, its height.
        self.sees_box = False

    def on_resume(self, obs):
        """The plan's frame: the true one shifted by the hidden grip offset (finger vs wrist pose,
        what the table touch measures). Box past `stood_rad`: lift off; turning, or at the stop
        with the finger on its face: follow its arc; at the face within `resume_place_tol_m` of
        push height: push on; elsewhere (lifting 1.5 cm in place overshot the corner): to the face.
        Depth and trim start at the held target."""
        env, finger = self.env, np.array([0.0, 0.0, -FINGER_DROP_M])
        e = env.tool_pose()[:3] + finger - env.tool_point_world(finger)
        box, edge, angle, held = env.geometry()["box_pos"], env.pivot_edge(), env.box_angle(), env.held_target()[:3]
        self.sees_box, self.y, self.target = True, float(box[1]), held.copy()
        self.pivot = np.array([env.stop_x + e[0], edge[2] + e[2]])
        face_x = float(edge[0] + 2 * BOX_HALF[0] + e[0])    # the end face of the box lying on its edge
        self.start = np.array([face_x + self.r + self.clearance_m, self.pivot[1] + self.contact_height_m])
        at_face = env._finger_before_face() and env.contact_gap()[0] < self.clearance_m
        if angle > self.stood_rad:
            self.phase = "release"
        elif at_face and (angle > np.deg2rad(1.0) or edge[0] - env.stop_x < 0.004):
            self.phase, self.theta = "pivot", float(angle)
            self.pivot[0] = float(edge[0] + e[0])
            d = held[[0, 2]] - np.array([0.0, FINGER_DROP_M]) - self.pivot     # (x, z) from the pivot edge
            c, s_ = np.cos(self.theta), np.sin(self.theta)
            reach = (d[0] + s_ * self.contact_height_m) / c                  # L + r - depth
            self.depth = float(self.L + self.r - reach)
            # Turned past where the place matters: the held height (the finger rolls along the face);
            # before it, the planned height with the wrist's sag under load now.
            trim = d[1] - (s_ * reach + c * self.contact_height_m) if angle > PLACE_UNTIL_RAD else held[2] - env.tool_pose()[2]
            self.height_trim = float(np.clip(trim, -0.02, 0.02))
        elif at_face and abs(env.contact_place_error()[0]) <= self.resume_place_tol_m:
            self.phase, self.theta = "push", 0.0
            self.depth = float(self.pivot[0] + self.L + self.r - held[0])
            self.height_trim = float(np.clip(held[2] - self._finger_goal()[2], -0.02, 0.02))
        else:
            self.phase = "approach_face"

    def _finger_goal(self) -> np.ndarray:
        p = self.pivot + rot_xz(self.theta, np.array([self.L + self.r - self.depth, self.contact_height_m]))
        return np.array([p[0], self.y, p[1] + FINGER_DROP_M])

    def _box_theta(self, env) -> float:
        """The box angle read off the finger's own pose, assuming it touches the end face at the
        planned height (true while in contact and not slipping)."""
        rel = np.array([env.tool_pose()[0], env.tool_pose()[2] - FINGER_DROP_M]) - self.pivot
        return float(np.arctan2(rel[1], rel[0]) - np.arctan2(self.contact_height_m, self.L + self.r))

    def _move_to(self, goal: np.ndarray, speed: float) -> bool:
        step = goal - self.target
        n = np.linalg.norm(step)
        lim = speed * self.dt_s
        self.target = goal.copy() if n <= lim else self.target + step * (lim / n)
        return n <= lim

    def planned_force_world(self) -> np.ndarray:
        """The force the plan expects from the box on the finger (world, along the planned end-face
        normal), scaled by how far the planned depth has reached the nominal push depth."""
        if self.phase == "touch":   # the table where the plan's geometry puts it: a chunk feels it there
            depth = self.table_z + self.r + FINGER_DROP_M - self.target[2]
            return np.array([0.0, 0.0, max(depth, 0.0) * self.env.press_stiffness_n_per_m])
        if self.phase not in ("push", "pivot"):
            return np.zeros(3)
        force_des = self.push_n if self.theta < self.gentle_from_rad else self.gentle_n
        scale = float(np.clip(self.depth * self.env.press_stiffness_n_per_m / force_des, 0.0, 1.0))
        return force_des * scale * np.array([np.cos(self.theta), 0.0, np.sin(self.theta)])

    def act(self, obs):
        env, dt, fb = self.env, self.dt_s, self.cfg.force_feedback
        normal = np.array([np.cos(self.theta), 0.0, np.sin(self.theta)])   # end-face normal
        f_n = float(measured_force_world(obs) @ normal)
        force_des = self.push_n if self.theta < self.gentle_from_rad else self.gentle_n
        nominal = force_des / env.press_stiffness_n_per_m
        if self.phase == "approach":   # with feedback: touch the table ahead of the face to find its height
            above = np.array([self.touch_x, self.y, self.table_z + self.r + FINGER_DROP_M + 0.02])
            if self._move_to(above, self.approach_speed_m_s):
                self.phase = "touch"
        elif self.phase == "touch":
            self.target[2] -= self.touch_speed_m_s * dt
            if measured_force_world(obs)[2] > self.touch_n:
                self.table_z = env.tool_pose()[2] - FINGER_DROP_M - self.r
                self.pivot[1] = self.table_z
                self.start[1] = self.pivot[1] + self.contact_height_m
                self.target[2] = self.table_z + self.r + FINGER_DROP_M + 0.005
                self.phase = "approach_face"
        elif self.phase == "approach_face":
            above = np.array([self.start[0], self.y, max(self.start[1] + FINGER_DROP_M, self.target[2])])
            if self._move_to(above, self.reapproach_speed_m_s if self.sees_box else self.approach_speed_m_s):
                self.phase = "descend"
        elif self.phase == "descend":
            goal = np.array([self.start[0], self.y, self.start[1] + FINGER_DROP_M])
            if self._move_to(goal, self.reapproach_speed_m_s if self.sees_box else self.approach_speed_m_s) \
                    and settled_near(obs, goal):
                self.phase = "push"
        elif self.phase in ("push", "pivot"):
            late = self.phase == "pivot" and self._box_theta(env) > self.drop_from_rad
            if fb and late and f_n < self.drop_n:
                pass   # the box is running ahead (dropping past balance): do not chase it
            elif fb and (self.phase == "pivot" or f_n > self.touch_n):
                rate = self.cfg.force_loop_gain * (force_des - f_n) / env.press_stiffness_n_per_m * CONTROL_HZ
                lim = self.late_speed_m_s if late else self.push_speed_m_s   # slow: never chase a drop
                self.depth += float(np.clip(rate, -self.push_speed_m_s, lim)) * dt
            elif fb:   # not touching yet: advance until the finger feels the box
                self.depth += self.push_speed_m_s * dt
            else:
                self.depth = min(self.depth + self.push_speed_m_s * dt, nominal) if self.phase == "push" else nominal
            if self.phase == "push":
                tool_v = env.tool_velocity()[0]
                if self.sees_box:   # resumed by the operator: they see the box against the stop
                    arrived = f_n > 0.8 * force_des and env.pivot_edge()[0] - env.stop_x < 0.004
                else:
                    arrived = (f_n > 0.8 * force_des and abs(tool_v) < 0.004) if fb else self.depth >= nominal
                self.still_t = self.still_t + dt if arrived else 0.0
                if self.still_t >= 0.2:
                    if fb:   # the box sits against the stop: its pivot edge is L behind the finger
                        finger_x = env.tool_pose()[0]
                        self.pivot[0] = finger_x - self.r - self.L
                        self.depth = finger_x - (self.target[0])
                    self.phase = "pivot"
            else:
                ahead_ok = True
                if fb:
                    box_theta = self._box_theta(env)
                    # Near balance stop following and let the gentle push tip the box over.
                    ahead_ok = self.theta < box_theta + self.lead_max_rad and box_theta < self.balance_rad
                    # The box left the finger (it dropped past balance), or the operator sees it stand:
                    if (late and f_n < self.drop_n) or (self.sees_box and env.box_angle() > self.stood_rad):
                        self.phase = "release"
                elif self.theta >= self.release_rad:
                    self.phase = "release"
                if ahead_ok:
                    self.theta = min(self.theta + self.rate_rad_s * dt, np.pi / 2)
            if self.phase in ("push", "pivot"):
                # While pushing the lying box, hold the finger's height from its measured pose
                # (proprio): an arm's joint friction lets the wrist drift a centimetre or more off
                # its target in a 15 N push (v1), and a finger that climbs the end face rides over
                # the box's top. The trim is then kept while the box pivots.
                goal = self._finger_goal()
                # Resumed by the operator, the height is held until the box turns (they see it).
                if self.phase == "push" or (self.sees_box and env.box_angle() < PLACE_UNTIL_RAD):
                    err = float(goal[2] - obs["proprio"][2])
                    self.height_trim = float(np.clip(self.height_trim + per_step(0.3, dt) * err, -0.02, 0.02))
                self.target = goal + np.array([0.0, 0.0, self.height_trim])
        else:   # release: lift straight up, then back
            self._move_to(self.target + np.array([0.01, 0.0, 0.03]), 0.1)
        return np.array([self.target[0], self.target[1], self.target[2], 0.0, 0.0, 0.0])
