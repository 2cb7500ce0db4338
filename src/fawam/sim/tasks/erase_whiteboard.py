"""Erase Whiteboard: wipe the ink off an inclined board with a felt eraser.

Variation: board inclination about the y axis and stand height. Ink cells are erased only
while the eraser covers them, presses with a normal force inside the band and moves along the
board. Over-pressing jams the eraser (sustained force above the jam level).
Success: at least 95% of the ink cells erased. Perturbation: the board is tilted mid-episode.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation

from fawam.sim.env import ContactTaskEnv
from fawam.sim.experts import Expert, PressRegulator, measured_force_world, nearest_on_path, settled_near
from fawam.sim.robot import ToolSpec
from fawam.sim.scene import MOUNT_STIFFNESS_N_PER_M
from fawam.suite import WRENCH_HZ

BOARD_CENTER = np.array([0.0, 0.0, 0.08])
BOARD_HALF = (0.20, 0.15, 0.01)
INK_X = (-0.08, 0.08)      # ink region in the board frame, metres
INK_Y = (-0.04, 0.04)
CELL_M = 0.02
ERASER_HALF = (0.02, 0.03, 0.012)
INK_RGBA = np.array([0.1, 0.2, 0.8, 1.0])
BOARD_RGBA = np.array([0.96, 0.96, 0.96, 1.0])
ERASER_DROP_M = 0.05       # eraser centre below the wrist
TOOL_LEN_M = ERASER_DROP_M + ERASER_HALF[2]  # wrist to eraser face


def board_rotation(inclination: float) -> np.ndarray:
    """Board frame to world: tilted by the inclination about the world y axis."""
    return _board_rotation(float(inclination)).copy()


@functools.lru_cache(maxsize=64)
def _board_rotation(inclination: float) -> np.ndarray:      # asked every wrench tick, changed once
    return Rotation.from_euler("y", inclination).as_matrix()


class EraseWhiteboardEnv(ContactTaskEnv):
    task_name = "erase_whiteboard"
    instruction = "erase the ink from the whiteboard"
    variation_ranges = {"inclination_rad": (np.deg2rad(-15.0), np.deg2rad(15.0)),
                        "height_m": (-0.015, 0.015)}
    # Past 0.35 rad (and the 8 degree tilt) the eraser cannot lie flat within the wrist's 0.5 rad;
    # past 4 cm the raised board nears the eraser's start, the lowered ink leaves the reach.
    variation_limits = {"inclination_rad": (-0.35, 0.35), "height_m": (-0.04, 0.04)}
    # v1: the board stands on a spring mount along its normal (a whiteboard of this size, 1.5 kg).
    hidden_task_ranges = {"mount_stiffness_n_per_m": MOUNT_STIFFNESS_N_PER_M}
    mounted_body = "board"
    mount_mass_kg = 1.5
    perturbation_time_range_s = (3.0, 8.0)
    force_band_n = (5.0, 16.0)
    nominal_force_n = 10.0     # what the expert presses with; the simulated operator's target
    jam_force_n = 25.0
    jam_time_s = 0.25
    min_speed_m_s = 0.01
    erase_time_s = 0.12        # time under the eraser, in band and moving, to clear a cell
    success_fraction = 0.95
    run_on_s = 4.0             # a demonstration shows the turn after its stroke, into the next lane
    max_force_n = 60.0
    workspace_lo = np.array([-0.28, -0.2, 0.05, -0.5, -0.5, -0.5])
    workspace_hi = np.array([0.28, 0.2, 0.4, 0.5, 0.5, 0.5])
    home_pose = np.array([-0.12, 0.0, 0.26, 0.0, 0.0, 0.0])
    scene_center = BOARD_CENTER
    tool = ToolSpec(
        geoms_xml=f"""
        <geom name="handle" type="box" size="0.012 0.02 0.02" pos="0 0 -0.02" rgba="0.15 0.15 0.6 1" contype="0" conaffinity="0" mass="0.05"/>
        <geom name="eraser" type="box" size="{ERASER_HALF[0]} {ERASER_HALF[1]} {ERASER_HALF[2]}" pos="0 0 -{ERASER_DROP_M}" rgba="0.9 0.9 0.85 1" mass="0.1" contype="0" conaffinity="0"/>""",
        contact_geoms=("eraser",),
    )

    def __init__(self, *args, **kwargs):
        xs = np.arange(INK_X[0] + CELL_M / 2, INK_X[1], CELL_M)
        ys = np.arange(INK_Y[0] + CELL_M / 2, INK_Y[1], CELL_M)
        self.cells_xy = np.array([(x, y) for x in xs for y in ys])  # [N, 2] board frame
        super().__init__(*args, **kwargs)
        self._cell_geoms = np.array([self.geom_id(f"ink{i}") for i in range(len(self.cells_xy))])
        self._board_body = self.body_id("board")
        self._mocap = self.model.body_mocapid[self._board_body]
        self._board_geom = np.array([self.geom_id("board")])

    def scene_xml(self) -> str:
        ink = "\n".join(
            f'      <geom name="ink{i}" type="box" size="{CELL_M / 2 * 0.95:.4f} {CELL_M / 2 * 0.95:.4f} 0.0005" '
            f'pos="{x:.4f} {y:.4f} 0.0005" rgba="0.1 0.2 0.8 1" contype="0" conaffinity="0"/>'
            for i, (x, y) in enumerate(self.cells_xy))
        bx, by, bz = BOARD_HALF
        c = BOARD_CENTER
        return f"""
    <geom name="stand" type="box" size="0.12 0.1 {(c[2] - 0.02) / 2 + 0.15:.4f}" pos="{c[0]} {c[1]} {(c[2] - 0.02) / 2 - 0.15:.4f}" rgba="0.35 0.3 0.25 1" contype="0" conaffinity="0"/>
    <body name="board" mocap="true" pos="{c[0]} {c[1]} {c[2]}">
{self.mount_xml()}
      <geom name="board" type="box" size="{bx} {by} {bz}" pos="0 0 -{bz}" rgba="0.96 0.96 0.96 1" contype="0" conaffinity="0"/>
      <geom name="frame" type="box" size="{bx + 0.01} {by + 0.01} {bz * 0.9}" pos="0 0 -{bz * 1.2}" rgba="0.5 0.5 0.55 1" contype="0" conaffinity="0"/>
{ink}
{self.mount_xml(closing=True)}
    </body>"""

    def contact_xml(self) -> str:
        return ('    <pair geom1="eraser" geom2="board" condim="3" friction="0.35 0.35 0.005 0.0001 0.0001" '
                'solref="0.01 1" solreffriction="0.2 1"/>')

    # ---- variation and perturbation ---------------------------------------------------------
    def sample_perturbation(self, rng):
        sign = rng.choice([-1.0, 1.0])
        return {"delta_inclination_rad": float(sign * rng.uniform(np.deg2rad(4.0), np.deg2rad(8.0)))}

    def _set_board(self, theta: float, height: float) -> None:
        self.board_theta, self.board_height = theta, height
        self.data.mocap_pos[self._mocap] = BOARD_CENTER + np.array([0.0, 0.0, height])
        self.data.mocap_quat[self._mocap] = Rotation.from_euler("y", theta).as_quat(scalar_first=True)  # (w, x, y, z)

    def reset_task(self, variation):
        self._set_board(variation["inclination_rad"], variation["height_m"])
        self.ink = np.ones(len(self.cells_xy))
        self.model.geom_rgba[self._cell_geoms] = INK_RGBA

    def apply_perturbation(self, frac):
        theta = self.variation["inclination_rad"] + frac * self.perturbation["delta_inclination_rad"]
        self._set_board(theta, self.variation["height_m"])

    # ---- task physics ----------------------------------------------------------------------
    def board_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin, rotation) of the board's surface now: where its mount holds it, moved along
        its normal by the spring mount (v1)."""
        R = board_rotation(self.board_theta)
        return BOARD_CENTER + np.array([0.0, 0.0, self.board_height]) + R[:, 2] * self.mount_deflection_m(), R

    def task_tick(self, contact_n):
        dt = 1.0 / WRENCH_HZ
        board_n, _ = self.contact_force(self._board_geom)
        self.track_jam(board_n)
        lo, hi = self.force_band_n
        if not lo <= board_n <= hi:
            return
        origin, R = self.board_frame()
        vel_board = R.T @ self.tool_velocity()[:3]
        if np.linalg.norm(vel_board[:2]) < self.min_speed_m_s:
            return
        center_board = R.T @ (self.tool_point_world([0.0, 0.0, -TOOL_LEN_M]) - origin)
        yaw = self.tool_pose()[5]
        rel = self.cells_xy - center_board[:2]
        c, s = np.cos(-yaw), np.sin(-yaw)
        local = rel @ np.array([[c, s], [-s, c]])  # cell centres in the eraser frame
        under = (np.abs(local[:, 0]) <= ERASER_HALF[0]) & (np.abs(local[:, 1]) <= ERASER_HALF[1])
        if under.any():
            self.ink[under] = np.maximum(0.0, self.ink[under] - dt / self.erase_time_s)
            # Opaque blend towards the board colour, hidden when clean: translucent geoms cost
            # about 3x the render time on the CPU rasteriser.
            ink = self.ink[under, None]
            rgba = ink * INK_RGBA + (1.0 - ink) * BOARD_RGBA
            rgba[:, 3] = np.where(ink[:, 0] > 0.0, 1.0, 0.0)
            self.model.geom_rgba[self._cell_geoms[under]] = rgba

    def progress(self):
        return float(np.mean(self.ink <= 0.0))

    def task_status(self):
        return self.progress() >= self.success_fraction, None

    def geometry(self):
        return {"center": BOARD_CENTER.copy(), "inclination_rad": float(self.board_theta),
                "height_m": float(self.board_height)}

    def contact_gap(self) -> tuple[float, np.ndarray]:
        """Privileged, for the simulated operator: (signed distance of the eraser face from the true
        board plane along its normal, < 0 pressed in; that outward normal, world)."""
        origin, R = self.board_frame()
        return float((self.tool_point_world([0.0, 0.0, -TOOL_LEN_M]) - origin) @ R[:, 2]), R[:, 2].copy()


class EraseWhiteboardExpert(Expert):
    """Strokes lanes across the ink region on the (estimated) board plane, pressing 10 N."""

    force_des_n = 10.0
    speed_m_s = 0.06
    clearance_m = 0.03
    lanes_y = (-0.02, 0.02)
    stroke_x = (-0.1, 0.1)

    def estimate(self, geo):
        est = dict(geo)
        est["inclination_rad"] = geo["inclination_rad"] + self.angle_noise()
        est["height_m"] = geo["height_m"] + self.pos_noise()
        return est

    def on_reset(self, obs):
        env = self.env
        self.press = PressRegulator(self.cfg, self.force_des_n, env.press_stiffness_n_per_m, self.dt_s)
        x0, x1 = self.stroke_x
        # Board-frame waypoints: above the first lane, down, then boustrophedon strokes.
        path = []
        for i, y in enumerate(self.lanes_y * 4):
            xa, xb = (x0, x1) if i % 2 == 0 else (x1, x0)
            path += [(xa, y), (xb, y)]
        self.path = np.array(path)
        self.seg, self.s = 0, 0.0
        self.phase = "approach"
        self.depth_m = -self.clearance_m  # negative: above the surface
        self.approach_p = None   # the approach's planned eraser point, board frame
        self.descend_p = self.path[0]   # where the descent comes down (board frame x, y)

    def on_resume(self, obs):
        """From the eraser's place on the true board: on it (or within the clearance above it) the
        stroke goes on from the point of the path nearest the held target, the one the eraser is moving along, at
        the depth the held target presses; higher up, the approach starts from where it is."""
        origin, R = self._surface()
        cur = R.T @ (self.env.tool_point_world([0, 0, -TOOL_LEN_M]) - origin)
        held = R.T @ (self.env.held_target()[:3] - origin)
        heading = (R.T @ self.env.tool_velocity()[:3])[:2]
        self.seg, self.s = nearest_on_path(self.path, held[:2], heading)   # the held target's place: no jump
        if self.seg == len(self.path) - 2 and self.s >= np.linalg.norm(self.path[-1] - self.path[-2]) - 1e-9:
            self.seg, self.s = 0, 0.0         # past the last stroke: the pattern again
        a, b = self.path[self.seg], self.path[self.seg + 1]
        self.descend_p = a + (b - a) * self.s / max(np.linalg.norm(b - a), 1e-9)
        f_n = float(measured_force_world(obs) @ R[:, 2])
        if f_n > 2.0 or cur[2] < 0.005:
            self.phase = "stroke"
            self.depth_m = TOOL_LEN_M - float(held[2])
            self.press.offset_m = self.depth_m
        elif cur[2] < 1.5 * self.clearance_m:
            self.phase = "descend"
            self.depth_m = TOOL_LEN_M - float(held[2])
        else:
            self.seg, self.s, self.descend_p = 0, 0.0, self.path[0]
            self.approach_p = cur.copy()

    def _surface(self):
        g = self.geo
        return g["center"] + np.array([0.0, 0.0, g["height_m"]]), board_rotation(g["inclination_rad"])

    def planned_force_world(self) -> np.ndarray:
        """The force the plan expects from the board on the tool (world): F_des along the estimated
        normal, scaled by how far the planned depth has reached the nominal press depth."""
        if self.phase == "approach":
            return np.zeros(3)
        return self.force_des_n * float(np.clip(self.depth_m / self.press.nominal_m, 0.0, 1.0)) * self._surface()[1][:, 2]

    def act(self, obs):
        env = self.env
        dt = self.dt_s
        origin, R = self._surface()
        normal = R[:, 2]
        f_n = float(measured_force_world(obs) @ normal)
        p = self.path[min(self.seg, len(self.path) - 1)]
        if self.phase == "approach":
            self.depth_m = -self.clearance_m
            target_xy = self.path[0]
            cur = R.T @ (env.tool_point_world([0, 0, -TOOL_LEN_M]) - origin)
            if self.approach_p is None:
                self.approach_p = cur.copy()
            # The planned point walks to above the lane's start at most 4 mm a step (12 cm/s); the
            # eraser follows it. Arrived: the plan is there and the wrist at rest near it.
            goal = np.array([target_xy[0], target_xy[1], self.clearance_m])
            self.approach_p += np.clip(goal - self.approach_p, -0.12 * dt, 0.12 * dt)
            if np.linalg.norm(self.approach_p - goal) < 1e-9 and settled_near(obs, obs["proprio"][:3] + R @ (goal - cur)):
                self.phase = "descend"
            self.depth_m = -self.approach_p[2]
            p = target_xy
        elif self.phase == "descend":
            self.depth_m, touching = self.press.descend(self.depth_m, f_n, speed_m_s=0.03, touch_n=2.0)
            if touching:
                self.phase = "stroke"
            p = self.descend_p
        else:
            self.depth_m = self.press.update(f_n, True)
            self.s += self.speed_m_s * dt
            a, b = self.path[self.seg], self.path[self.seg + 1]
            if self.s >= np.linalg.norm(b - a) and self.seg + 2 < len(self.path):
                self.s -= np.linalg.norm(b - a)
                self.seg += 1
                a, b = self.path[self.seg], self.path[self.seg + 1]
            L = max(np.linalg.norm(b - a), 1e-9)
            p = a + (b - a) * min(self.s / L, 1.0)
        if self.phase == "approach":
            p = self.approach_p[:2]
        contact_point = origin + R @ np.array([p[0], p[1], 0.0])
        wrist = contact_point + normal * (TOOL_LEN_M - self.depth_m)
        theta = self.geo["inclination_rad"]
        return np.array([wrist[0], wrist[1], wrist[2], 0.0, theta, 0.0])
