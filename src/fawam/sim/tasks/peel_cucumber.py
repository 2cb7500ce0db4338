"""Peel Cucumber: peel the skin strip off the top of a cucumber lying on a table.

Geometry: the cucumber is a capsule lying along x on a table; both are one mocap body, so the
table height can change mid-episode. A strip of skin tiles runs along the top line of the
capsule. The peeler is a handle with a thin blade below the wrist (blade along y, across the
cucumber); only the blade touches the cucumber (explicit contact pair).

Variation: table height, uniform in +-2.5 cm around nominal.

Peeling (checked at the 120 Hz wrench rate, from the true blade-cucumber normal force):
a tile is peeled while the blade covers it, the normal force lies inside the band
[4.5, 11.5] N and the blade moves along the cucumber axis at >= 1 cm/s (a swivel peeler cuts
both ways); a tile is gone after about its own length of such travel under the blade.
Jammed: the blade-cucumber force above 15 N for 0.25 s (the blade bit too deep).
The press stiffness (the 600 N/m impedance in series with the contact, 597 N/m) makes the band
+-5.9 mm of press depth around the 8 N target; with a flat top line that error is the same
along the whole stroke, so a camera-grade height estimate (1 cm std) pressed open loop leaves
the band (or jams) in about half of the episodes.
Success: every tile of the strip peeled. Perturbation: the table (cucumber) height changes by
8-15 mm, up or down, over 0.5 s at a seeded time during the stroke.
"""

from __future__ import annotations

import numpy as np

from fawam.sim.env import ContactTaskEnv
from fawam.sim.experts import Expert, PressRegulator, measured_force_world, settled_near
from fawam.sim.robot import ToolSpec
from fawam.suite import WRENCH_HZ

TABLE_TOP = np.array([0.0, 0.0, 0.0])   # nominal table-top centre (the mocap body origin)
TABLE_HALF = (0.2, 0.12, 0.015)
CUKE_RADIUS_M = 0.02
CUKE_HALF_LEN_M = 0.11     # cylinder part; the caps add one radius at each end
TILE_LEN_M = 0.02
TILES_X = np.arange(-0.08 + TILE_LEN_M / 2, 0.08, TILE_LEN_M)  # tile centres, cucumber frame
TILE_HALF_Y_M = 0.006
BLADE_HALF = (0.006, 0.02, 0.0015)
BLADE_DROP_M = 0.06        # blade centre below the wrist
TOOL_LEN_M = BLADE_DROP_M + BLADE_HALF[2]  # wrist to blade edge
SKIN_RGBA = np.array([0.12, 0.38, 0.12, 1.0])
FLESH_RGBA = np.array([0.85, 0.92, 0.62, 1.0])


class PeelCucumberEnv(ContactTaskEnv):
    task_name = "peel_cucumber"
    instruction = "peel the skin strip off the top of the cucumber"
    variation_ranges = {"height_m": (-0.025, 0.025)}
    # v1: the cucumber's radius, unseen at the cameras' 128 x 96 (a few pixels either way): a
    # U.S. No. 1 Small cucumber is 1-1/2 to 2 inches (38-51 mm) across (USDA, 7 CFR 51.2227).
    hidden_task_ranges = {"cucumber_radius_m": (0.019, 0.0255)}
    # Past 5 cm (and the 15 mm shift) the raised cucumber nears the blade's start pose, or the
    # lowered one leaves the wrist's reach (workspace z >= 3 cm).
    variation_limits = {"height_m": (-0.05, 0.05)}
    perturbation_time_range_s = (2.5, 5.0)
    force_band_n = (4.5, 11.5)
    nominal_force_n = 8.0      # what the expert presses with; the simulated operator's target
    jam_force_n = 15.0
    jam_time_s = 0.25
    # Blade on cucumber, measured with a 2000 N/m impedance: 1970 N/m in series (7.87 N at 4 mm).
    contact_stiffness_n_per_m = 1.31e5
    min_speed_m_s = 0.01
    max_force_n = 60.0
    workspace_lo = np.array([-0.25, -0.15, 0.03, -0.5, -0.5, -0.5])
    workspace_hi = np.array([0.25, 0.15, 0.35, 0.5, 0.5, 0.5])
    home_pose = np.array([-0.095, 0.0, 0.2, 0.0, 0.0, 0.0])
    scene_center = TABLE_TOP + np.array([0.0, 0.0, 2 * CUKE_RADIUS_M])
    tool = ToolSpec(
        geoms_xml=f"""
        <geom name="handle" type="box" size="0.008 0.01 0.022" pos="0 0 -0.022" rgba="0.75 0.2 0.15 1" contype="0" conaffinity="0" mass="0.05"/>
        <geom name="fork_l" type="box" size="0.002 0.002 0.008" pos="0 -{BLADE_HALF[1]} -{BLADE_DROP_M - 0.008}" rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0" mass="0.005"/>
        <geom name="fork_r" type="box" size="0.002 0.002 0.008" pos="0 {BLADE_HALF[1]} -{BLADE_DROP_M - 0.008}" rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0" mass="0.005"/>
        <geom name="fork_top" type="box" size="0.003 {BLADE_HALF[1]} 0.002" pos="0 0 -0.044" rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0" mass="0.005"/>
        <geom name="blade" type="box" size="{BLADE_HALF[0]} {BLADE_HALF[1]} {BLADE_HALF[2]}" pos="0 0 -{BLADE_DROP_M}" rgba="0.85 0.85 0.9 1" mass="0.02" contype="0" conaffinity="0"/>""",
        contact_geoms=("blade",),
    )

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._tile_geoms = np.array([self.geom_id(f"skin{i}") for i in range(len(TILES_X))])
        self._mocap = self.model.body_mocapid[self.body_id("table")]
        self._cuke_geom = np.array([self.geom_id("cucumber")])
        self._tiles_local = np.stack([TILES_X, np.zeros_like(TILES_X), np.full_like(TILES_X, 2 * CUKE_RADIUS_M)], 1)
        self.cuke_radius_m = CUKE_RADIUS_M

    def scene_xml(self) -> str:
        r = CUKE_RADIUS_M
        tiles = "\n".join(
            f'      <geom name="skin{i}" type="box" size="{TILE_LEN_M / 2 * 0.96:.4f} {TILE_HALF_Y_M} 0.0006" '
            f'pos="{x:.4f} 0 {2 * r - 0.0003:.4f}" rgba="{" ".join(map(str, SKIN_RGBA))}" contype="0" conaffinity="0"/>'
            for i, x in enumerate(TILES_X))
        tx, ty, tz = TABLE_HALF
        leg_h = 0.2
        legs = "\n".join(
            f'      <geom type="box" size="0.012 0.012 {leg_h / 2}" pos="{sx * (tx - 0.02)} {sy * (ty - 0.02)} {-2 * tz - leg_h / 2}" '
            f'rgba="0.4 0.3 0.22 1" contype="0" conaffinity="0"/>'
            for sx in (-1, 1) for sy in (-1, 1))
        c = TABLE_TOP
        return f"""
    <body name="table" mocap="true" pos="{c[0]} {c[1]} {c[2]}">
      <geom name="table" type="box" size="{tx} {ty} {tz}" pos="0 0 -{tz}" rgba="0.6 0.45 0.3 1" contype="0" conaffinity="0"/>
{legs}
      <geom name="cucumber" type="capsule" size="{r} {CUKE_HALF_LEN_M}" pos="0 0 {r}" zaxis="1 0 0" rgba="0.2 0.45 0.18 1" contype="0" conaffinity="0"/>
{tiles}
    </body>"""

    def contact_xml(self) -> str:
        return ('    <pair geom1="blade" geom2="cucumber" condim="3" friction="0.3 0.3 0.005 0.0001 0.0001" '
                'solref="0.01 1" solreffriction="0.2 1"/>\n'
                '    <pair geom1="blade" geom2="table" condim="3" friction="0.3 0.3 0.005 0.0001 0.0001" '
                'solref="0.01 1" solreffriction="0.2 1"/>')

    # ---- variation and perturbation ---------------------------------------------------------
    def sample_perturbation(self, rng):
        sign = rng.choice([-1.0, 1.0])
        return {"delta_height_m": float(sign * rng.uniform(0.008, 0.015))}

    def _set_table(self, height: float) -> None:
        self.table_height = height
        self.data.mocap_pos[self._mocap] = TABLE_TOP + np.array([0.0, 0.0, height])

    def _set_radius(self, r: float) -> None:
        """Resize the compiled cucumber (radius r, same length) and lay its skin on its new top line."""
        m, g = self.model, self._cuke_geom[0]
        self.cuke_radius_m = r
        m.geom_size[g, 0] = r
        m.geom_pos[g, 2] = r
        m.geom_rbound[g] = r + CUKE_HALF_LEN_M
        m.geom_aabb[g, 3:] = (r, r, r + CUKE_HALF_LEN_M)
        m.geom_pos[self._tile_geoms, 2] = 2 * r - 0.0003
        self._tiles_local[:, 2] = 2 * r

    def reset_task(self, variation):
        if "cucumber_radius_m" in self.hidden:      # v1; v0's compiled cucumber stays as it is
            self._set_radius(self.hidden["cucumber_radius_m"])
        self._set_table(variation["height_m"])
        self.skin = np.ones(len(TILES_X))
        self.model.geom_rgba[self._tile_geoms] = SKIN_RGBA

    def apply_perturbation(self, frac):
        self._set_table(self.variation["height_m"] + frac * self.perturbation["delta_height_m"])

    # ---- task physics ----------------------------------------------------------------------
    def task_tick(self, contact_n):
        dt = 1.0 / WRENCH_HZ
        cuke_n, _ = self.contact_force(self._cuke_geom)
        self.track_jam(cuke_n)
        lo, hi = self.force_band_n
        if not lo <= cuke_n <= hi:
            return
        speed = abs(self.tool_velocity()[0])  # along the cucumber axis (world x)
        if speed < self.min_speed_m_s:
            return
        R = self.tool_rotation()
        blade = self.tool_point_world([0.0, 0.0, -BLADE_DROP_M])
        tiles = TABLE_TOP + np.array([0.0, 0.0, self.table_height]) + self._tiles_local
        local = (tiles - blade) @ R  # tile centres in the blade frame, [N, 3]
        under = (np.abs(local[:, 0]) <= BLADE_HALF[0] + TILE_LEN_M / 2) & (np.abs(local[:, 1]) <= BLADE_HALF[1] - TILE_HALF_Y_M)
        under &= self.skin > 0.0
        if under.any():
            self.skin[under] = np.maximum(0.0, self.skin[under] - speed * dt / TILE_LEN_M)
            s = self.skin[under][:, None]
            self.model.geom_rgba[self._tile_geoms[under]] = s * SKIN_RGBA + (1.0 - s) * FLESH_RGBA

    def progress(self):
        return float(np.mean(self.skin <= 0.0))

    def task_status(self):
        return bool(np.all(self.skin <= 0.0)), None

    def geometry(self):
        top = TABLE_TOP + np.array([0.0, 0.0, self.table_height + 2 * self.cuke_radius_m])
        return {"top_center": top, "height_m": float(self.table_height), "radius_m": self.cuke_radius_m}

    def contact_gap(self) -> tuple[float, np.ndarray]:
        """Privileged, for the simulated operator: (height of the blade edge above the true top line
        of the cucumber, < 0 pressed in; the outward normal there, world +z)."""
        top_z = TABLE_TOP[2] + self.table_height + 2 * self.cuke_radius_m
        return float(self.tool_point_world([0.0, 0.0, -TOOL_LEN_M])[2] - top_z), np.array([0.0, 0.0, 1.0])


class PeelCucumberExpert(Expert):
    """Strokes the blade back and forth along the cucumber's top line, pressing 8 N."""

    force_des_n = 8.0
    speed_m_s = 0.04
    approach_speed_m_s = 0.15
    descent_speed_m_s = 0.03
    clearance_m = 0.03
    stroke_x = (-0.095, 0.095)
    settle_s = 0.3
    touch_n = 2.0

    def estimate(self, geo):
        est = dict(geo)
        dz = self.pos_noise()
        est["height_m"] = geo["height_m"] + dz
        est["top_center"] = geo["top_center"] + np.array([0.0, 0.0, dz])
        return est

    def on_reset(self, obs):
        env = self.env
        self.press = PressRegulator(self.cfg, self.force_des_n, env.press_stiffness_n_per_m, self.dt_s)
        self.phase = "approach"
        self.target = obs["proprio"][:3].astype(np.float64).copy()
        self.depth_m = -self.clearance_m
        self.x = self.stroke_x[0]
        self.direction = 1.0
        self.settle_t = 0.0

    def on_resume(self, obs):
        """From the blade's place over the true cucumber: on it, the stroke goes on from where the
        blade is, the way it is moving, at the depth the held target presses; within the clearance
        above it, the descent comes down there; higher up, the approach starts from the held target."""
        gap, _ = self.env.contact_gap()
        top = self.geo["top_center"]
        held = self.env.held_target()[:3]
        self.target = held.copy()
        self.x = float(np.clip(held[0], *self.stroke_x))       # where the held target is: no jump
        v_x = float(self.env.tool_velocity()[0])
        self.direction = -1.0 if v_x < -1e-3 or (abs(v_x) <= 1e-3 and self.x >= self.stroke_x[1]) else 1.0
        f_n = float(measured_force_world(obs)[2])
        if f_n > self.touch_n or gap < 0.003:
            self.phase = "stroke"
            self.depth_m = float(top[2] + TOOL_LEN_M - held[2])
            self.press.offset_m = self.depth_m
        elif gap < 1.5 * self.clearance_m:
            self.phase = "descend"
            self.depth_m = float(top[2] + TOOL_LEN_M - held[2])

    def planned_force_world(self) -> np.ndarray:
        """The force the plan expects from the cucumber on the blade (world, along the estimated +z)."""
        if self.phase == "approach":
            return np.zeros(3)
        return np.array([0.0, 0.0, self.force_des_n * float(np.clip(self.depth_m / self.press.nominal_m, 0.0, 1.0))])

    def act(self, obs):
        dt = self.dt_s
        top = self.geo["top_center"]
        f_n = float(measured_force_world(obs)[2])
        if self.phase == "approach":
            goal = np.array([self.x, top[1], top[2] + TOOL_LEN_M + self.clearance_m])
            step = goal - self.target
            n = np.linalg.norm(step)
            lim = self.approach_speed_m_s * dt
            self.target = goal if n <= lim else self.target + step * (lim / n)
            if n <= lim and settled_near(obs, goal):
                self.phase = "descend"
        elif self.phase == "descend":
            self.depth_m, touching = self.press.descend(self.depth_m, f_n, self.descent_speed_m_s, self.touch_n)
            if touching:
                self.phase = "settle"
        elif self.phase == "settle":
            self.depth_m = self.press.update(f_n, True)
            self.settle_t += dt
            if self.settle_t >= self.settle_s:
                self.phase = "stroke"
        else:
            self.depth_m = self.press.update(f_n, True)
            self.x += self.direction * self.speed_m_s * dt
            if not self.stroke_x[0] <= self.x <= self.stroke_x[1]:
                self.x = float(np.clip(self.x, *self.stroke_x))
                self.direction = -self.direction
        if self.phase != "approach":
            self.target = np.array([self.x, top[1], top[2] + TOOL_LEN_M - self.depth_m])
        return np.array([self.target[0], self.target[1], self.target[2], 0.0, 0.0, 0.0])
