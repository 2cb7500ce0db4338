"""The simulated intervention operator: stands in for FACTR teleoperation (SPEC 3; paper Sec. 3.3).

On the real system a leader arm tracks the policy's command while the policy runs; when the
operator sees abnormal contact they take the leader arm and correct the rest of the chunk, and
the recorded residual target is `corrected command - base command`. Here the operator watches
privileged contact state instead of feeling it:

  the true normal force on the tool at each 120 Hz tick (SimRobot.status()["period_contact_force_n"]),
  the task's force band `env.force_band_n` and force target `env.nominal_force_n`,
  `env.contact_gap()`: the tool's signed distance from the true surface and its outward normal,
  `env.contact_place_error()` (optional; Pivot Box only): how far the tool sits from the place
  it should push on the surface (the finger's height on the box's end face), and which way.

Abnormal contact (any of):
  over     the force above the band (pressing too hard; jamming is the extreme of it), or a force
           rising so fast that it will leave the band within `lookahead_s` (a person sees the
           trend: a 0.25 s reaction cannot catch a press that jams 0.25 s after it peaks)
  under    in contact, the force below the band (too light to do the work)
  lost     no contact while the tool hovers within `near_gap_m` of the surface, neither coming
           down onto it nor leaving it, or is past where the surface is: the policy misses it
  place    in contact, but off its place on the surface by more than `place_tol_m` (Pivot Box:
           too high on the face slides over the corner, too low jams)

Reaction: at the onset of abnormal contact the operator draws a human reaction delay (uniform in
`delay_s` = 0.2-0.3 s, seeded); if contact is still abnormal when it has passed, they take over
from the next 30 Hz command on (so 0.2-0.33 s after the onset). A transient that is over before
then (a full step of nominal contact, e.g. touching down through the band's low edge) is ignored.

Correction: an offset of the target along the true surface normal, `corrected = base - delta n`
(delta > 0 presses in), driven by the force error like the experts' PressRegulator (the integral
of F_nominal - F) but gently (a loop gain of ~0.3 per step at the contact stiffness), with a dead
band (a force within half the way from the target to the nearer band edge is left alone, as a
person is content with "about right"), and rate limited: it grows by at most 2 N's worth of depth
and backs off by at most 4 N's per 30 Hz step (3.3 and 6.7 mm at the 600 N/m impedance), so it
starts from zero and never jumps. Past the surface without
touching it, pressing deeper is no use and the offset holds. Where the task has a place, a
second offset along its direction (rate limited to 1 mm a step) moves the tool back to it. The
correction applies to every command while the operator holds on, across chunk boundaries (the
rest of the current chunk, then the next ones while still needed). Rotations are not corrected.

Letting go, with hysteresis: once the force has stayed inside the band shrunk by
`release_margin` (15%) of its width at each end for `release_hold_s` (0.4 s), *and* the base
command alone would stay inside it too (the force without the correction, F - K delta, at the
press stiffness K; and the place without the place offset), the operator eases the offsets back
to zero at 1 mm a step and lets go. A policy that deliberately leaves the surface (its command
moving away faster than `leave_speed_m_s` over 0.2 s) is let go at once (ramped). Abnormal
contact while easing off takes hold again immediately.

Gate label: 1 for every command that carries the operator's offset (holding or easing off),
0 elsewhere, where the corrected command equals the base command bit for bit.

In the runtime the operator is a command hook (fawam.runtime.hook, which it fits structurally):
the loop calls it on every 30 Hz action-step boundary with the command it is about to send and the
robot's status, whose privileged part (fawam.sim.robot_io.SimRobot: the true contact force at each
tick of the period just run) the operator watches; it returns its corrected command, or None
where it leaves the command alone (gate 0):

    op = InterventionOperator(env, seed=operator_seed(seed))
    ControlLoop(SimRobot(env), policy, hook=op).run(seed=seed)
    # per step: op.observe(the period just run), then op.correct(command) -> (corrected, gate)
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from fawam.sim.env import ContactTaskEnv
from fawam.sim.experts import ExpertConfig, PressRegulator
from fawam.suite import CONTACT_THRESHOLD_N

IDLE, WAITING, HOLDING, EASING = 0, 1, 2, 3          # operator phases (recorded per step)
PHASE_NAMES = ("idle", "waiting", "holding", "easing")
ABNORMAL_KINDS = ("over", "under", "lost", "place")


def operator_seed(seed: int) -> int:
    """The operator's own seed (its reaction delays) for an episode seed: fixed, distinct from
    the expert's (fawam.sim.rollout.expert_seed)."""
    return (7_919 * (seed + 3) + 104_729) % (2**31)


@dataclass(frozen=True)
class OperatorConfig:
    delay_s: tuple[float, float] = (0.2, 0.3)   # human reaction time, drawn per intervention
    lookahead_s: float = 0.15         # a force rising fast enough to leave the band within this: "over" already
    near_gap_m: float = 0.01          # hovering closer than this above the surface without contact: lost
    hover_speed_m_s: float = 0.01     # ... unless the tool moves along the normal faster than this
    leave_speed_m_s: float = 0.02     # the base command moving off the surface this fast (over 0.2 s): it leaves
    # The press-in offset in force units (depth = force / the task's press stiffness), so the
    # correction's force dynamics do not depend on the impedance setting:
    loop_gain: float = 0.3            # fraction of the force error corrected per 30 Hz step
    satisfied_frac: float = 0.5       # a force within half the way from the target to the nearer band edge is left alone
    max_rate_n_s: float = 60.0        # the offset grows by at most 2 N's worth per 30 Hz step ...
    backoff_rate_n_s: float = 120.0   # ... and backs off by at most 4 N's (pulling back from a jam is faster)
    max_offset_n: float = 40.0
    place_tol_m: float = 0.003        # tasks with a place to push (pivot: the height on the face): tolerance
    place_gain: float = 0.3           # fraction of the place error corrected per step ...
    place_rate_m_s: float = 0.03      # ... at most 1 mm per step
    max_place_m: float = 0.012
    release_margin: float = 0.15      # hysteresis: let go only inside the band shrunk by 15% of its width
    release_hold_s: float = 0.4       # ... held that long

    def validate(self) -> None:
        lo, hi = self.delay_s
        if not 0.0 <= lo <= hi:
            raise ValueError(f"delay_s {self.delay_s} must be 0 <= lo <= hi")
        for name in ("near_gap_m", "hover_speed_m_s", "leave_speed_m_s", "loop_gain", "max_rate_n_s",
                     "backoff_rate_n_s", "max_offset_n", "place_tol_m", "place_gain", "place_rate_m_s", "max_place_m",
                     "release_hold_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"OperatorConfig.{name} must be positive, got {v}")
        if self.lookahead_s < 0 or not 0.0 <= self.release_margin < 0.5 or not 0.0 <= self.satisfied_frac < 1.0:
            raise ValueError(f"lookahead_s {self.lookahead_s} must be >= 0, release_margin "
                             f"{self.release_margin} and satisfied_frac {self.satisfied_frac} in [0, 1)")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["delay_s"] = list(self.delay_s)
        return d

    def max_step_m(self, dt_s: float, stiffness_n_per_m: float) -> float:
        """The most the correction moves the command in one step (both parts at their fastest), at
        the task's press stiffness."""
        press_m_s = max(self.max_rate_n_s, self.backoff_rate_n_s) / stiffness_n_per_m
        return float(np.hypot(press_m_s, self.place_rate_m_s) * dt_s)


def checked_base(base_action) -> np.ndarray:
    """The base command as a float64 [6] target pose; ValueError for anything else."""
    base = np.asarray(base_action, dtype=np.float64)
    if base.shape != (6,) or not np.all(np.isfinite(base)):
        raise ValueError(f"base action must be a finite [6] target pose, got {base!r}")
    return base


class InterventionOperator:
    """A simulated operator correcting a policy's commands along the true surface normal (and,
    where the task has one, towards the right place on the surface)."""

    KINDS = ABNORMAL_KINDS          # the abnormal-contact kinds it tells apart (summary counts)

    def __init__(self, env, config: OperatorConfig | None = None, seed: int | None = None):
        self.env = env.unwrapped
        if not isinstance(self.env, ContactTaskEnv):
            raise TypeError(f"{type(self.env).__name__} is not a task environment: the operator needs its "
                            "force_band_n, nominal_force_n and contact_gap() (fawam.sim.env.ContactTaskEnv)")
        self.cfg = config or OperatorConfig()
        self.cfg.validate()
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.dt_s = self.env.dt_s
        self.reset()

    # ---- episode state ---------------------------------------------------------------------------
    def reset(self, info: dict | None = None) -> None:
        """Start an episode (after env.reset)."""
        self.phase = IDLE
        self.delta_m = 0.0                  # press-in offset along the true normal (> 0: deeper)
        self.place_m = 0.0                  # offset along the task's place direction (pivot: up the face)
        self._onset_t: float | None = None
        self._react_t: float | None = None
        self._kind: str | None = None
        self._calm_s = 0.0
        self._force_n = 0.0
        self._base_hist: deque = deque(maxlen=7)   # the last 0.2 s of base targets (positions)
        self._press: PressRegulator | None = None
        self.interventions: list[dict] = []     # one record per take-over: onset, reaction, kind, end

    @property
    def engaged(self) -> bool:
        return self.phase in (HOLDING, EASING)

    # ---- what the operator sees --------------------------------------------------------------------
    def band(self) -> tuple[float, float]:
        lo, hi = self.env.force_band_n
        return float(lo), float(hi)

    def inner_band(self) -> tuple[float, float]:
        lo, hi = self.band()
        m = self.cfg.release_margin * (hi - lo)
        return (lo + m if lo > 0 else 0.0), hi - m

    def place_error(self) -> tuple[float, np.ndarray | None]:
        """(error m, direction) of the tool's place on the surface; (0, None) for tasks without one."""
        return self.env.contact_place_error()

    def _satisfied(self, force_n: float) -> float:
        """The force as the regulator sees it: inside the satisfied band, the target itself (no error)."""
        lo, hi = self.band()
        nom = float(self.env.nominal_force_n)
        w = self.cfg.satisfied_frac * max(0.0, min(nom - lo, hi - nom))
        return nom if abs(force_n - nom) <= w else force_n

    def force_kind(self, force_n: float) -> str | None:
        lo, hi = self.band()
        if force_n > hi:
            return "over"
        if CONTACT_THRESHOLD_N <= force_n < lo:
            return "under"
        return None

    def abnormal(self, force_n: float, rate_n_s: float = 0.0) -> str | None:
        """The kind of abnormal contact now, from the force, its rate and the contact geometry (None: nominal)."""
        kind = self.force_kind(force_n)
        if kind is not None:
            return kind
        lo, hi = self.band()
        if force_n >= CONTACT_THRESHOLD_N:
            if rate_n_s > 0 and force_n + rate_n_s * self.cfg.lookahead_s > hi:
                return "over"               # pressing in fast: it will be too hard before anyone can react
            if abs(self.place_error()[0]) > self.cfg.place_tol_m:
                return "place"
            return None
        if lo <= 0:
            return None                     # no contact wanted now
        gap, normal = self.env.contact_gap()
        v_n = float(self.env.tool_velocity()[:3] @ normal)
        hovering = gap < self.cfg.near_gap_m and abs(v_n) < self.cfg.hover_speed_m_s
        if hovering or gap < -self.cfg.near_gap_m:     # hovering just above it, or past where it is
            return "lost"
        return None

    # ---- the runtime's command hook ----------------------------------------------------------------
    def on_command(self, command, state: dict, step=None) -> np.ndarray | None:
        """Watch the action period just run (`state` from SimRobot.status()), then correct the
        command of the step about to run; None where the operator leaves it alone (gate 0)."""
        self.observe({"contact_force_n": state["period_contact_force_n"], "wrench_t_s": state["period_t_s"]})
        if command is None:              # no chunk: the runtime holds, there is nothing to correct
            return None
        corrected, gate = self.correct(command)
        return corrected if gate else None

    # ---- the two calls per control step --------------------------------------------------------
    def correct(self, base_action) -> tuple[np.ndarray, int]:
        """The command to send for the step about to run and its gate label (1: operator's)."""
        base = checked_base(base_action)
        t = self.env.t_s
        self._base_hist.append(base[:3].copy())
        if self.phase == WAITING and t >= self._react_t - 1e-9:
            self._take_over(t)
        if not self.engaged:
            return base.copy(), 0
        c, dt, k = self.cfg, self.dt_s, self.env.press_stiffness_n_per_m
        gap, normal = self.env.contact_gap()
        place_err, place_dir = self.place_error()
        if len(self._base_hist) > 1:
            away = float((self._base_hist[-1] - self._base_hist[0]) @ normal) / ((len(self._base_hist) - 1) * dt)
            if away > c.leave_speed_m_s:
                self._ease_off()             # the policy is leaving the surface on purpose
        if self.phase == HOLDING:
            # The integral of the force error, outside the satisfied band around the target (pivot's
            # target follows the box: 14 N, then 6 N, then none).
            self._press.force_des_n = float(self.env.nominal_force_n)
            force = self._satisfied(self._force_n)
            if force < CONTACT_THRESHOLD_N and gap < -c.near_gap_m:
                force = self._press.force_des_n    # past the surface without touching it: deeper is no use
            target = self._press.update(force, True)
            self.delta_m += float(np.clip(target - self.delta_m, -c.backoff_rate_n_s / k * dt, c.max_rate_n_s / k * dt))
            self._press.offset_m = self.delta_m                 # it integrates on from where the offset is
            if place_dir is not None:
                goal = float(np.clip(self.place_m - c.place_gain * place_err, -c.max_place_m, c.max_place_m))
                self.place_m += float(np.clip(goal - self.place_m, -c.place_rate_m_s * dt, c.place_rate_m_s * dt))
        else:
            self.delta_m -= float(np.clip(self.delta_m, -c.max_rate_n_s / k * dt, c.max_rate_n_s / k * dt))
            self.place_m -= float(np.clip(self.place_m, -c.place_rate_m_s * dt, c.place_rate_m_s * dt))
        if self.phase == EASING and self.delta_m == 0.0 and self.place_m == 0.0:
            self._let_go(t)                  # eased off completely: this command is the policy's again
            return base.copy(), 0
        corrected = base.copy()
        corrected[:3] -= self.delta_m * normal
        if place_dir is not None:
            corrected[:3] += self.place_m * place_dir
        return corrected, 1

    def observe(self, info: dict) -> None:
        """Watch the contact during the step just run (its 120 Hz tick records)."""
        forces = np.asarray(info["contact_force_n"], dtype=np.float64)
        times = np.asarray(info["wrench_t_s"], dtype=np.float64)
        valid = times > 0                   # a step cut short by the episode end leaves zero slots
        forces, times = forces[valid], times[valid]
        if len(forces) == 0:
            return
        self._force_n = float(forces[-1])
        rate = self._force_rate(forces, times)
        # Force readings are judged tick by tick; the rate, the place and a lost contact need the
        # tool's state, known at the step's end only: they are judged on its last tick.
        kinds = [self.force_kind(f) for f in forces[:-1]] + [self.abnormal(forces[-1], rate)]
        first = next((i for i, k in enumerate(kinds) if k is not None), None)
        if self.phase == IDLE:
            if first is not None:
                self.phase = WAITING
                self._onset_t, self._kind = float(times[first]), kinds[first]
                self._react_t = self._onset_t + float(self.rng.uniform(*self.cfg.delay_s))
        elif self.phase == WAITING:
            if self._transient_over(first is None):     # over before the operator reacted
                self.phase, self._onset_t, self._react_t = IDLE, None, None
        elif self.phase == EASING:
            if first is not None:           # still holding the leader arm: take hold again at once
                self.phase = HOLDING
                self._calm_s = 0.0
        elif self.phase == HOLDING:
            self._calm_s = self._calm_s + self.dt_s if self._calm(forces) else 0.0
            if self._calm_s >= self.cfg.release_hold_s - 1e-9:
                self._ease_off()

    def _force_rate(self, forces: np.ndarray, times: np.ndarray) -> float:
        """dF/dt (N/s) the operator sees: over the period just run."""
        return float((forces[-1] - forces[0]) / (times[-1] - times[0])) if len(forces) > 1 else 0.0

    def _transient_over(self, nominal_now: bool) -> bool:
        """While waiting: the abnormal contact was a transient (here: one step of nominal contact)."""
        return nominal_now

    def _calm(self, forces: np.ndarray) -> bool:
        """While holding: the contact is right, and would stay right with the base command alone."""
        lo, hi = self.inner_band()
        without = self._force_n - self.env.press_stiffness_n_per_m * self.delta_m   # the base command alone
        place_err, place_dir = self.place_error()
        return bool(all(lo <= x <= hi for x in forces) and (lo <= without <= hi or abs(self.delta_m) < 1e-4)
                    and (place_dir is None or (abs(place_err) <= self.cfg.place_tol_m
                                               and abs(place_err - self.place_m) <= self.cfg.place_tol_m)))

    # ---- transitions ----------------------------------------------------------------------------------
    def _take_over(self, t: float) -> None:
        self.phase = HOLDING
        self._calm_s = 0.0
        press_cfg = ExpertConfig(mode="privileged", force_loop_gain=self.cfg.loop_gain,
                                 max_offset_n=self.cfg.max_offset_n)
        self._press = PressRegulator(press_cfg, float(self.env.nominal_force_n), self.env.press_stiffness_n_per_m,
                                     self.dt_s)
        self._press.offset_m = self.delta_m
        self.interventions.append({"onset_t_s": self._onset_t, "reaction_t_s": t, "kind": self._kind,
                                   "delay_s": t - self._onset_t, "end_t_s": None})

    def _ease_off(self) -> None:
        if self.phase == HOLDING:
            self.phase = EASING

    def _let_go(self, t: float) -> None:
        self.phase = IDLE
        self._onset_t = self._react_t = self._kind = None
        if self.interventions:
            self.interventions[-1]["end_t_s"] = t

    def summary(self) -> dict:
        """Per-episode intervention statistics for meta.json."""
        ivs = self.interventions
        return {"interventions": len(ivs), "kinds": {k: sum(iv["kind"] == k for iv in ivs) for k in self.KINDS},
                "records": [dict(iv) for iv in ivs]}
