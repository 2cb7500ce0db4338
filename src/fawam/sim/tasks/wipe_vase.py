"""Wipe Vase: wipe the dirt off the curved side of a vase lying on a stand, with a sponge.

Geometry: the vase lies on its side along x. Its body is a capsule (radius 6 cm, 24 cm
cylinder part) with a narrow neck at the head (-x) end and a foot at the tail (+x) end. The
head rests on a fixed stand; the vase is a mocap body pivoting about a point of its axis above
that stand, so raising or lowering the tail changes its inclination. A tail stand follows the
tail. Dirt cells (7 along the axis x 5 around the circumference, in rows at 0, +-10 and +-20
degrees about the top line) cover the upper side of the body; a cell fades to the vase's colour
as it is cleaned and disappears when clean. The sponge is a box below the wrist; only it
touches the vase (explicit contact pair). The vase frame: x along the axis towards the tail,
z up through the top line; a surface point is (x, phi), phi the angle around the axis from the
top line towards +y. The flat sponge face touches the round body along a line, so the wrist
must tilt by phi about the axis (and by the inclination along it) to keep the face normal.

Variation: inclination (tail up positive), uniform in +-12 degrees about the head pivot.

Cleaning (checked at the 120 Hz wrench rate, from the true sponge-vase normal force): a dirt
cell is cleaned while its centre lies under the sponge face (within 22 mm along the axis and
16 mm of arc around it of the sponge centre), the normal force lies inside the band
[4, 14] N and the sponge slides over the surface at >= 1 cm/s; a cell needs 0.15 s of such
wiping. Jammed: the force above 20 N for 0.25 s (the sponge pressed into the vase and stuck).
Over_force: above 40 N at any tick. At the press stiffness (the 600 N/m impedance in series
with the contact, 595 N/m) the band is +-8.4 mm of press depth around the 9 N target; a camera
estimate (1 cm position, 3 degree inclination error over the 19 cm stroke) takes an open-loop
press out of the band along part of the stroke.
Success: at least 95% of the dirt cells cleaned (34 of 35).
Perturbation: the tail is raised or lowered by 15-30 mm (the inclination changes by 2.6-5.2
degrees about the head pivot) over 0.5 s at a seeded time during the wiping.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fawam.sim.env import ContactTaskEnv
from fawam.sim.experts import Expert, PressRegulator, measured_force_world, nearest_on_path, settled_near
from fawam.sim.robot import ToolSpec
from fawam.sim.scene import MOUNT_STIFFNESS_N_PER_M
from fawam.suite import WRENCH_HZ, rotation_angles, rotation_matrix

PIVOT = np.array([-0.15, 0.0, 0.15])   # head pivot on the vase axis, world
PIVOT_TO_CENTER_M = 0.15               # pivot to the body centre along the axis
VASE_RADIUS_M = 0.06
BODY_HALF_LEN_M = 0.12                 # cylinder part of the body capsule
TAIL_X_M = PIVOT_TO_CENTER_M + BODY_HALF_LEN_M + VASE_RADIUS_M  # pivot to the tail end, 0.33 m
CELL_X_M = 0.02
CELL_PHI_RAD = np.deg2rad(10.0)
CELLS_X = np.arange(-0.07 + CELL_X_M / 2, 0.07, CELL_X_M)       # 7 columns, vase frame
CELLS_PHI = np.deg2rad(np.array([-20.0, -10.0, 0.0, 10.0, 20.0]))  # 5 rows around the top line
SPONGE_HALF = (0.022, 0.016, 0.012)
SPONGE_DROP_M = 0.05       # sponge centre below the wrist
TOOL_LEN_M = SPONGE_DROP_M + SPONGE_HALF[2]  # wrist to sponge face
DIRT_RGBA = np.array([0.42, 0.3, 0.16, 1.0])
VASE_RGBA = np.array([0.22, 0.42, 0.72, 1.0])


def vase_rotation(inclination: float) -> np.ndarray:
    """Vase frame to world: a positive inclination raises the tail (+x end)."""
    return Rotation.from_euler("y", -inclination).as_matrix()


def surface_normal_local(phi: float) -> np.ndarray:
    return np.array([0.0, np.sin(phi), np.cos(phi)])


class WipeVaseEnv(ContactTaskEnv):
    task_name = "wipe_vase"
    instruction = "wipe the dirt off the side of the vase"
    variation_ranges = {"inclination_rad": (np.deg2rad(-12.0), np.deg2rad(12.0))}
    # Below -15 degrees the tail sinks into the table; past 25 degrees (and the 5 degree raise)
    # the wrist's tilt along the axis nears its 0.7 rad limit.
    variation_limits = {"inclination_rad": (np.deg2rad(-15.0), np.deg2rad(25.0))}
    # v1: the vase lies on a spring mount along its frame's z (a ceramic vase of this size, 1 kg).
    hidden_task_ranges = {"mount_stiffness_n_per_m": MOUNT_STIFFNESS_N_PER_M}
    mounted_body = "vase"
    mount_mass_kg = 1.0
    perturbation_time_range_s = (4.0, 9.0)
    force_band_n = (4.0, 14.0)
    nominal_force_n = 9.0      # what the expert presses with; the simulated operator's target
    jam_force_n = 20.0
    jam_time_s = 0.25
    # Sponge on vase, measured with a 2000 N/m impedance: 1950 N/m in series.
    contact_stiffness_n_per_m = 7.8e4
    min_speed_m_s = 0.01
    clean_time_s = 0.15        # wiping time, in band and moving, to clear a cell
    success_fraction = 0.95
    run_on_s = 4.0             # a demonstration shows the turn after its stroke, into the next lane
    max_force_n = 40.0
    workspace_lo = np.array([-0.28, -0.2, 0.08, -0.7, -0.7, -0.7])
    workspace_hi = np.array([0.28, 0.2, 0.45, 0.7, 0.7, 0.7])
    home_pose = np.array([-0.1, 0.0, 0.36, 0.0, 0.0, 0.0])
    scene_center = PIVOT + np.array([PIVOT_TO_CENTER_M, 0.0, 0.0])
    tool = ToolSpec(
        geoms_xml=f"""
        <geom name="handle" type="box" size="0.01 0.014 0.018" pos="0 0 -0.02" rgba="0.2 0.5 0.25 1" contype="0" conaffinity="0" mass="0.05"/>
        <geom name="sponge" type="box" size="{SPONGE_HALF[0]} {SPONGE_HALF[1]} {SPONGE_HALF[2]}" pos="0 0 -{SPONGE_DROP_M}" rgba="0.95 0.85 0.25 1" mass="0.03" contype="0" conaffinity="0"/>""",
        contact_geoms=("sponge",),
    )

    def __init__(self, *args, **kwargs):
        self.cells_xphi = np.array([(x, p) for x in CELLS_X for p in CELLS_PHI])  # [N, 2] vase frame
        super().__init__(*args, **kwargs)
        self._cell_geoms = np.array([self.geom_id(f"dirt{i}") for i in range(len(self.cells_xphi))])
        self._vase_mocap = self.model.body_mocapid[self.body_id("vase")]
        self._stand_mocap = self.model.body_mocapid[self.body_id("tail_stand")]
        self._sponge_geom = self.geom_id("sponge")

    def scene_xml(self) -> str:
        r, h, d = VASE_RADIUS_M, BODY_HALF_LEN_M, PIVOT_TO_CENTER_M
        rr = r + 0.0003
        dirt = "\n".join(
            f'      <geom name="dirt{i}" type="box" size="{CELL_X_M / 2 * 0.95:.4f} {r * CELL_PHI_RAD / 2 * 0.95:.4f} 0.0006" '
            f'pos="{d + x:.4f} {rr * np.sin(p):.5f} {rr * np.cos(p):.5f}" euler="{-p:.5f} 0 0" '
            f'rgba="{" ".join(map(str, DIRT_RGBA))}" contype="0" conaffinity="0"/>'
            for i, (x, p) in enumerate(self.cells_xphi))
        head_top = PIVOT[2] - np.sqrt(r**2 - (h - d) ** 2 if d > h else r**2)
        px, pz = PIVOT[0], PIVOT[2]
        return f"""
    <geom name="table" type="box" size="0.32 0.2 0.015" pos="0 0 -0.015" rgba="0.55 0.42 0.3 1" contype="0" conaffinity="0"/>
    <geom name="head_stand" type="box" size="0.03 0.045 {head_top / 2:.4f}" pos="{px} 0 {head_top / 2:.4f}" rgba="0.3 0.28 0.26 1" contype="0" conaffinity="0"/>
    <body name="tail_stand" mocap="true" pos="{px + d + h} 0 0">
      <geom name="tail_stand" type="box" size="0.03 0.045 0.08" pos="0 0 -0.08" rgba="0.3 0.28 0.26 1" contype="0" conaffinity="0"/>
    </body>
    <body name="vase" mocap="true" pos="{px} 0 {pz}">
{self.mount_xml()}
      <geom name="vase" type="capsule" size="{r}" fromto="{d - h} 0 0 {d + h} 0 0" rgba="{" ".join(map(str, VASE_RGBA))}" contype="0" conaffinity="0"/>
      <geom name="neck" type="cylinder" size="0.026 0.04" pos="{d - h - r - 0.02:.4f} 0 0" euler="0 1.5708 0" rgba="{" ".join(map(str, VASE_RGBA))}" contype="0" conaffinity="0"/>
      <geom name="lip" type="cylinder" size="0.034 0.006" pos="{d - h - r - 0.06:.4f} 0 0" euler="0 1.5708 0" rgba="0.85 0.8 0.6 1" contype="0" conaffinity="0"/>
      <geom name="foot" type="cylinder" size="0.045 0.008" pos="{d + h + r - 0.012:.4f} 0 0" euler="0 1.5708 0" rgba="0.85 0.8 0.6 1" contype="0" conaffinity="0"/>
{dirt}
{self.mount_xml(closing=True)}
    </body>"""

    def contact_xml(self) -> str:
        return ('    <pair geom1="sponge" geom2="vase" condim="3" friction="0.4 0.4 0.005 0.0001 0.0001" '
                'solref="0.01 1" solreffriction="0.2 1"/>')

    # ---- variation and perturbation ---------------------------------------------------------
    def sample_perturbation(self, rng):
        sign = rng.choice([-1.0, 1.0])
        return {"delta_tail_height_m": float(sign * rng.uniform(0.015, 0.03))}

    def _set_vase(self, theta: float) -> None:
        self.vase_theta = theta
        R = vase_rotation(theta)
        self._vase_R, self._vase_center = R, PIVOT + R[:, 0] * PIVOT_TO_CENTER_M
        self.data.mocap_pos[self._vase_mocap] = PIVOT
        self.data.mocap_quat[self._vase_mocap] = Rotation.from_euler("y", -theta).as_quat(scalar_first=True)  # (w, x, y, z)
        # The tail stand carries the body's tail end from below.
        under_tail = PIVOT + R @ np.array([PIVOT_TO_CENTER_M + BODY_HALF_LEN_M, 0.0, -VASE_RADIUS_M])
        self.data.mocap_pos[self._stand_mocap] = under_tail

    def reset_task(self, variation):
        self._set_vase(variation["inclination_rad"])
        self.dirt = np.ones(len(self.cells_xphi))
        self.model.geom_rgba[self._cell_geoms] = DIRT_RGBA

    def apply_perturbation(self, frac):
        # Raise the tail end by frac * delta: a rotation about the head pivot.
        theta0 = self.variation["inclination_rad"]
        tail_z = TAIL_X_M * np.sin(theta0) + frac * self.perturbation["delta_tail_height_m"]
        self._set_vase(float(np.arcsin(np.clip(tail_z / TAIL_X_M, -1.0, 1.0))))

    # ---- task physics ----------------------------------------------------------------------
    def vase_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(body centre, rotation) of the vase frame in the world now: where its stands hold it,
        moved along the frame's z by the spring mount (v1)."""
        return self._vase_center + self._vase_R[:, 2] * self.mount_deflection_m(), self._vase_R.copy()

    def task_tick(self, contact_n):
        dt = 1.0 / WRENCH_HZ
        # The sponge-vase pair is the only tool contact, so the total is the vase force.
        self.track_jam(contact_n)
        lo, hi = self.force_band_n
        if not lo <= contact_n <= hi:
            return
        center, R = self.vase_frame()
        d = self.data
        face = d.geom_xpos[self._sponge_geom] - d.geom_xmat[self._sponge_geom, 2::3] * SPONGE_HALF[2]
        q = R.T @ (face - center)  # sponge face centre, vase frame
        phi = np.arctan2(q[1], q[2])
        v = R.T @ self.tool_velocity()[:3]  # wrist velocity, vase frame
        radial = surface_normal_local(phi)
        if np.linalg.norm(v - (v @ radial) * radial) < self.min_speed_m_s:
            return
        dphi = (self.cells_xphi[:, 1] - phi + np.pi) % (2 * np.pi) - np.pi
        under = (np.abs(self.cells_xphi[:, 0] - q[0]) <= SPONGE_HALF[0]) & (np.abs(dphi) * VASE_RADIUS_M <= SPONGE_HALF[1])
        under &= self.dirt > 0.0
        if under.any():
            self.dirt[under] = np.maximum(0.0, self.dirt[under] - dt / self.clean_time_s)
            # Opaque fade to the vase colour, then hidden (alpha 0 is not drawn): transparent
            # geoms would cost more to render than the whole scene.
            left = self.dirt[under][:, None]
            rgba = left * DIRT_RGBA + (1.0 - left) * VASE_RGBA
            rgba[:, 3] = np.where(left[:, 0] > 0.0, 1.0, 0.0)
            self.model.geom_rgba[self._cell_geoms[under]] = rgba

    def progress(self):
        return float(np.mean(self.dirt <= 0.0))

    def task_status(self):
        return self.progress() >= self.success_fraction, None

    def geometry(self):
        center, _ = self.vase_frame()
        return {"center": center, "inclination_rad": float(self.vase_theta), "radius_m": VASE_RADIUS_M}

    def contact_gap(self) -> tuple[float, np.ndarray]:
        """Privileged, for the simulated operator: (distance of the sponge face centre from the true
        vase surface, < 0 pressed in; the outward surface normal nearest it, world)."""
        d = self.data
        face = d.geom_xpos[self._sponge_geom] - d.geom_xmat[self._sponge_geom, 2::3] * SPONGE_HALF[2]
        center, R = self.vase_frame()
        q = R.T @ (face - center)
        rho = float(np.hypot(q[1], q[2]))
        radial = np.array([0.0, q[1], q[2]]) / rho if rho > 1e-9 else np.array([0.0, 0.0, 1.0])
        return rho - VASE_RADIUS_M, R @ radial


class WipeVaseExpert(Expert):
    """Wipes three lanes along the vase axis (the top line and 22 degrees either side of it),
    keeping the sponge normal to the (estimated) curved surface and pressing 9 N; it slides
    around the circumference from one lane to the next without lifting, back over the lanes
    once more, then lifts off."""

    force_des_n = 9.0
    speed_m_s = 0.06
    approach_speed_m_s = 0.15
    approach_rot_rad_s = 1.0
    descent_speed_m_s = 0.03
    lift_speed_m_s = 0.05
    clearance_m = 0.03
    stroke_x = (-0.095, 0.095)
    # Boustrophedon over the three lanes and back (a cell the first pass missed gets another).
    lanes_phi = np.deg2rad(np.array([-22.0, 0.0, 22.0, 0.0, -22.0, 0.0, 22.0]))
    settle_s = 0.3
    touch_n = 2.0

    def estimate(self, geo):
        est = dict(geo)
        est["center"] = geo["center"] + np.array([self.pos_noise(), self.pos_noise(), self.pos_noise()])
        est["inclination_rad"] = geo["inclination_rad"] + self.angle_noise()
        return est

    def on_reset(self, obs):
        env = self.env
        self.press = PressRegulator(self.cfg, self.force_des_n, env.press_stiffness_n_per_m, self.dt_s)
        x0, x1 = self.stroke_x
        path = []
        for i, phi in enumerate(self.lanes_phi):
            xa, xb = (x0, x1) if i % 2 == 0 else (x1, x0)
            path += [(xa, phi), (xb, phi)]
        self.path = np.array(path)  # [K, 2] surface waypoints (x, phi)
        r = self.geo["radius_m"]
        self.seg_len = np.hypot(np.diff(self.path[:, 0]), r * np.diff(self.path[:, 1]))
        self.s = 0.0
        self.phase = "approach"
        self.pose = obs["proprio"][:6].astype(np.float64).copy()
        self.depth_m = -self.clearance_m  # negative: above the surface
        self.settle_t = 0.0
        self.R_vase = vase_rotation(self.geo["inclination_rad"])

    def on_resume(self, obs):
        """From the sponge's place on the true vase: on it, the wipe goes on from the nearest point
        of the lanes, the one it is moving along, at the depth the held target presses (the lanes
        done: it lifts off); within the clearance above it, the descent comes down there; higher
        up, the approach starts from the held target."""
        env, r = self.env, self.geo["radius_m"]
        center, R = self.geo["center"], self.R_vase
        held = env.held_target()
        q = R.T @ (held[:3] + rotation_matrix(held[3:]) @ np.array([0.0, 0.0, -TOOL_LEN_M]) - center)   # held: no jump
        phi = float(np.arctan2(q[1], q[2]))
        v = R.T @ env.tool_velocity()[:3]
        heading = np.array([v[0], v[1] * np.cos(phi) - v[2] * np.sin(phi)])     # along x, around (m/s)
        scaled = self.path * np.array([1.0, r])                                  # [K, 2] metres
        seg, along = nearest_on_path(scaled, np.array([q[0], r * phi]), heading)
        self.s = float(self.seg_len[:seg].sum() + along)
        self.pose = env.held_target().copy()
        gap, _ = env.contact_gap()
        x, phi_p = self._surface_point()
        point, normal = self._wrist_pose(x, phi_p, TOOL_LEN_M)
        depth = TOOL_LEN_M - float((self.pose[:3] - point[:3]) @ normal)
        if self.s >= self.seg_len.sum() - 1e-9:
            self.phase, self.depth_m = "lift", depth
        elif float(measured_force_world(obs) @ normal) > self.touch_n or gap < 0.003:
            self.phase, self.depth_m = "wipe", depth
            self.press.offset_m = depth
        elif gap < 1.5 * self.clearance_m:
            self.phase, self.depth_m = "descend", depth

    def _surface_point(self) -> tuple[float, float]:
        """(x, phi) of the path at arc length s."""
        s = self.s
        for i, L in enumerate(self.seg_len):
            if s <= L or i == len(self.seg_len) - 1:
                a, b = self.path[i], self.path[i + 1]
                return tuple(a + (b - a) * min(s / max(L, 1e-9), 1.0))
            s -= L
        return tuple(self.path[-1])

    def _wrist_pose(self, x: float, phi: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
        """Target wrist pose with the sponge face `depth` below the estimated surface at
        (x, phi) and the sponge normal to it; and that surface normal (world)."""
        R = self.R_vase
        r = self.geo["radius_m"]
        n_local = surface_normal_local(phi)
        point = self.geo["center"] + R @ (np.array([x, 0.0, 0.0]) + r * n_local)
        normal = R @ n_local
        wrist = point + normal * (TOOL_LEN_M - depth)
        sponge_R = R @ Rotation.from_euler("x", -phi).as_matrix()     # sponge normal to the surface at phi
        return np.concatenate([wrist, rotation_angles(sponge_R)]), normal

    def planned_force_world(self) -> np.ndarray:
        """The force the plan expects from the vase on the sponge (world, along the estimated normal)."""
        if self.phase == "approach":
            return np.zeros(3)
        x, phi = self._surface_point()
        scale = float(np.clip(self.depth_m / self.press.nominal_m, 0.0, 1.0))
        return self.force_des_n * scale * self._wrist_pose(x, phi, 0.0)[1]

    def act(self, obs):
        dt = self.dt_s
        x, phi = self._surface_point()
        _, normal = self._wrist_pose(x, phi, 0.0)
        f_n = float(measured_force_world(obs) @ normal)
        if self.phase == "approach":
            goal, _ = self._wrist_pose(x, phi, -self.clearance_m)
            step = goal - self.pose
            lin, rot = np.linalg.norm(step[:3]), np.linalg.norm(step[3:])
            k = min(1.0, self.approach_speed_m_s * dt / max(lin, 1e-9), self.approach_rot_rad_s * dt / max(rot, 1e-9))
            self.pose = self.pose + k * step
            if k >= 1.0 and settled_near(obs, goal):
                self.phase = "descend"
            return self.pose.copy()
        if self.phase == "descend":
            self.depth_m, touching = self.press.descend(self.depth_m, f_n, self.descent_speed_m_s, self.touch_n)
            if touching:
                self.phase = "settle"
        elif self.phase == "settle":
            self.depth_m = self.press.update(f_n, True)
            self.settle_t += dt
            if self.settle_t >= self.settle_s:
                self.phase = "wipe"
        elif self.phase == "wipe":
            self.depth_m = self.press.update(f_n, True)
            self.s += self.speed_m_s * dt
            if self.s >= self.seg_len.sum():
                self.phase = "lift"
        else:  # lift off once the path is done
            self.depth_m = max(self.depth_m - self.lift_speed_m_s * dt, -self.clearance_m)
        pose, _ = self._wrist_pose(x, phi, self.depth_m)
        return pose
