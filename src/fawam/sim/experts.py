"""Scripted experts: privileged geometry plus force feedback (SPEC section 3).

Every task's expert plans its motion from a geometry estimate and regulates the contact force
along the surface normal with an admittance loop on the filtered, tared wrist wrench. Three
modes make the contact gap measurable (issue: "contact matters"):

  privileged   true geometry, force feedback on           (the demonstrator)
  noisy        geometry with the error a 128x96 image leaves (about 5 mm and 3 degrees),
               force feedback off: the press depth is the open-loop F_des / K
  noisy_force  the same noisy geometry, force feedback restored
  blind        true geometry, force feedback off: the open-loop press depth F_des / K on the true
               surface (what a policy that knows the scene exactly but not the force would do)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fawam.suite import CONTROL_HZ, rotation_matrix

EXPERT_MODES = ("privileged", "noisy", "noisy_force", "blind")


@dataclass(frozen=True)
class ExpertConfig:
    mode: str = "privileged"
    pos_error_m: float = 0.010               # std of the geometry estimate's position error
    angle_error_rad: float = np.deg2rad(3.0)  # std of its angle error
    # The force loop, in force units so it does not depend on the impedance: each 30 Hz step the
    # pressing depth moves by force_loop_gain x (force error) / (press stiffness) ... (None: the
    # robot's, `expert_force_loop_gain`: the slower an arm answers a new target, the lower)
    force_loop_gain: float | None = None
    max_offset_n: float = 60.0               # ... within +- this force's worth of depth
    # The rate `act` is called at (None: the env's 30 Hz action rate). Every gain and speed is per
    # second, so the same plan runs at 10, 30 or 120 Hz (the recovery operator's and an oracle's use).
    rate_hz: float | None = None

    def validate(self) -> None:
        if self.mode not in EXPERT_MODES:
            raise ValueError(f"unknown expert mode {self.mode!r}; valid: {EXPERT_MODES}")
        if self.rate_hz is not None and not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"ExpertConfig.rate_hz must be positive, got {self.rate_hz}")

    @property
    def noisy(self) -> bool:
        return self.mode in ("noisy", "noisy_force")

    @property
    def force_feedback(self) -> bool:
        return self.mode in ("privileged", "noisy_force")


def measured_force_world(obs: dict) -> np.ndarray:
    """Latest filtered wrist force rotated into the world frame (environment on tool)."""
    pose = obs["proprio"][:6].astype(np.float64)
    return rotation_matrix(pose[3:]) @ obs["wrench"][-1, :3].astype(np.float64)


def per_step(fraction_per_30hz_step: float, dt_s: float) -> float:
    """The fraction of an error a first-order loop removes in a step of dt_s, for a loop that
    removes `fraction_per_30hz_step` of it per 30 Hz step: the same response per second at any rate."""
    steps = dt_s * CONTROL_HZ
    if abs(steps - 1.0) < 1e-12:
        return fraction_per_30hz_step       # at 30 Hz exactly the fraction (demonstrations unchanged)
    return 1.0 - (1.0 - fraction_per_30hz_step) ** steps


def nearest_on_path(path: np.ndarray, point: np.ndarray, heading: np.ndarray | None = None,
                    tie_m: float = 0.003) -> tuple[int, float]:
    """(segment index, distance along it) of the point of a polyline nearest `point` (both [.., 2],
    in metres). Paths that pass a place more than once (the experts' repeated lanes) have several
    nearest points: among those within `tie_m` of the nearest, one whose segment runs along
    `heading` (the tool's motion) if any, else the earliest (the most of the path still ahead)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    L = np.maximum(np.linalg.norm(ab, axis=1), 1e-12)
    u = np.clip(np.einsum("ij,ij->i", point - a, ab) / L**2, 0.0, 1.0)
    d = np.linalg.norm(a + ab * u[:, None] - point, axis=1)
    near = np.flatnonzero(d <= d.min() + tie_m)
    if heading is not None and np.linalg.norm(heading) > 1e-9:
        along = near[(ab[near] @ heading) > 0]
        near = along if len(along) else near
    i = int(near[0])
    return i, float(u[i] * L[i])


def settled_near(obs: dict, goal_m: np.ndarray, within_m: float = 0.025, still_m_s: float = 0.005) -> bool:
    """The wrist has come to rest near `goal_m` (world position): how an expert tells that a move
    has arrived. Not its distance alone: an arm's joint friction can hold the wrist millimetres
    short of its target (suite v1), where a floating tool (v0) reaches it exactly."""
    proprio = np.asarray(obs["proprio"], dtype=np.float64)
    return bool(np.linalg.norm(proprio[6:9]) < still_m_s and np.linalg.norm(proprio[:3] - goal_m[:3]) < within_m)


class PressRegulator:
    """Depth of the target below the estimated surface, along its normal.

    Open loop it is F_des / K (what an impedance controller needs for F_des on a surface
    exactly where the estimate says). With feedback it integrates the force error, which
    absorbs whatever the geometry estimate got wrong.
    """

    def __init__(self, cfg: ExpertConfig, force_des_n: float, stiffness_n_per_m: float, dt_s: float):
        self.cfg, self.force_des_n, self.dt_s = cfg, force_des_n, dt_s
        self.stiffness_n_per_m = stiffness_n_per_m
        self.nominal_m = force_des_n / stiffness_n_per_m
        self.max_offset_m = cfg.max_offset_n / stiffness_n_per_m
        self.offset_m = self.nominal_m

    def update(self, force_normal_n: float, in_contact_phase: bool) -> float:
        if self.cfg.force_feedback and in_contact_phase:
            err = self.force_des_n - force_normal_n
            self.offset_m += self.cfg.force_loop_gain * err / self.stiffness_n_per_m * self.dt_s * CONTROL_HZ
            self.offset_m = float(np.clip(self.offset_m, -self.max_offset_m, self.max_offset_m))
        return self.offset_m


    def descend(self, depth_m: float, force_normal_n: float, speed_m_s: float, touch_n: float) -> tuple[float, bool]:
        """One step of the guarded move onto the surface: with feedback, go in until the force
        passes `touch_n` (the estimate may be off either way); without, to the nominal depth.
        Returns (new depth, touching); on touching the regulator starts from that depth."""
        goal = self.max_offset_m if self.cfg.force_feedback else self.nominal_m
        depth_m = min(depth_m + speed_m_s * self.dt_s, goal)
        touching = force_normal_n > touch_n if self.cfg.force_feedback else depth_m >= goal
        if touching:
            self.offset_m = depth_m if self.cfg.force_feedback else goal
        return depth_m, touching


class Expert:
    """Base class; a task's expert plans from `self.geo` (true or estimated geometry)."""

    def __init__(self, env, config: ExpertConfig | None = None, seed: int | None = None):
        self.env = env.unwrapped
        self.cfg = config or ExpertConfig()
        self.cfg.validate()
        if self.cfg.force_loop_gain is None:
            self.cfg = replace(self.cfg, force_loop_gain=float(self.env.robot.expert_force_loop_gain))
        self.rng = np.random.default_rng(seed)
        self.dt_s = 1.0 / self.cfg.rate_hz if self.cfg.rate_hz else float(self.env.dt_s)

    def reset(self, obs: dict, info: dict) -> None:
        geo = self.env.geometry()
        self.geo_true = geo
        self.geo = self.estimate(geo) if self.cfg.noisy else geo
        self.t_s = 0.0
        self.on_reset(obs)

    def resume(self, obs: dict) -> None:
        """Take over an episode under way (the recovery operator, fawam.sim.recovery): plan from
        the true geometry as it is now (after any perturbation) and rebuild the phase, the place on
        the path and the press depth from the tool's state, so that the next `act` continues the
        task from where the tool is, starting at the target the controller holds (no jump)."""
        self.geo = self.geo_true = self.env.geometry()
        self.on_reset(obs)
        self.on_resume(obs)

    def on_resume(self, obs: dict) -> None:
        raise NotImplementedError(f"{type(self).__name__} cannot resume mid-episode")

    def estimate(self, geo: dict) -> dict:
        """The geometry a camera-based estimate would give; the task says which entries."""
        raise NotImplementedError

    def on_reset(self, obs: dict) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        raise NotImplementedError

    def planned_force_world(self) -> np.ndarray:
        """[3] the force the plan expects from the surface on the tool now (world frame): what a
        scripted chunk policy predicts as its wrench (fawam.policies.scripted)."""
        raise NotImplementedError

    def pos_noise(self) -> float:
        return float(self.rng.normal(0.0, self.cfg.pos_error_m))

    def angle_noise(self) -> float:
        return float(self.rng.normal(0.0, self.cfg.angle_error_rad))
