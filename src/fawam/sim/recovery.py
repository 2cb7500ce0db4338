"""The recovering operator: a person on the leader arm who can do the task (paper Sec. 3.3; SPEC 3).

The press operator (fawam.sim.operator.InterventionOperator) only trims the base command along
the surface normal, gently; on suite v1 it could not recover most failing Pivot and perturbed Peel
episodes of a chunk policy (docs/results/reproduce_small_v1), and a corrector learns only
corrections that succeed. This operator, the default for intervention data, takes over as the
paper's does: it watches the same privileged contact state, reacts to abnormal contact after a
human reaction delay (0.2-0.3 s, seeded), and then drives the command as the task's
force-feedback expert would from the state it finds (fawam.sim.experts.Expert.resume: the phase,
the place on the path and the press depth rebuilt from the true scene and the held target, so the
first corrected command is where the base command left the robot). It holds the rest of the
chunk and the next ones for as long as the task needs, then hands back without a jump.

Abnormal contact: the press operator's kinds (over, under, lost, place), and

  regress  the task's progress fell back from its best by more than `regress_frac` (Pivot Box: the
           box falling back as the finger slides over its corner, which the force band cannot see
           while the finger is off the end face)
  lost     also past the surface by more than `near_gap_m` where the band wants no force, once the
           task has wanted a push (Pivot Box: the finger slid over the box's top corner, or passed
           over the box without touching it); and, once
           contact was made, past it by more than `away_m` while the task wants a push (Pivot Box:
           a base pressing on the box top and drifting over it, away from the end face)
  stalled  contact was made, the task wants a push, there has been none for `stall_s` and the
           tool is not closing in on the surface: the base will not be back within the suite's
           no-contact rule (2 s; Pivot Box: a base that touched the box top and hangs back in front
           of the end face, where the band is silent)

Holding: every 30 Hz command is the expert's (`act` on the observation now, without images).
Where the task slips away even so (lost or regress for a reaction time while holding: the finger
slid off the box), the operator starts the expert again from the state it finds then.
Handing back (tasks not in `hold_to_end`): once the force has stayed inside the band shrunk by
`release_margin` for `release_hold_s` and the base command alone would keep it there (the force
with the base target instead, F + K (corrected - base) . n, inside that band; the base within
`handback_tangent_m` of the expert along the surface), the command moves from the expert's to the
base's over `handback_s` (corrected = base + w (expert - base), w from 1 to 0 in equal steps, the
expert still running); abnormal contact meanwhile takes hold again (w back to 1 at once would be a
jump: it climbs back at the same rate). Tasks in `hold_to_end` (Pivot Box, measured: a handed-back
1 Hz chunk policy jams or loses the box within the next chunk) are held to the end of the episode.

Labels as for the press operator: residual = corrected - base for every command, gate 1 while the
operator holds or hands back, 0 elsewhere (there corrected equals base bit for bit).
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from fawam.sim.operator import EASING, HOLDING, WAITING, InterventionOperator, OperatorConfig, checked_base
from fawam.suite import CONTACT_THRESHOLD_N

RECOVERY_KINDS = ("over", "under", "lost", "place", "regress", "stalled")
OPERATORS = ("recovery", "press")        # `fawam collect --interventions --operator`
# What an operator does beyond its config, in its id (operator_id): bumped when its code changes
# what it does with the same config. recovery 2: the contact phase starts with the task's nominal
# force (a Pivot base passing over the box untouched is lost again).
OPERATOR_REVISIONS = {"recovery": 2, "press": 1}


@dataclass(frozen=True)
class RecoveryConfig(OperatorConfig):
    # A person reads the force's trend over a tenth of a second, not one 30 Hz period (an arm's
    # stick-slip swings that by newtons), and acts on where it will be after a reaction time: a
    # push that will jam within 0.3 s is over already (the press operator's lookahead is 0.15 s).
    lookahead_s: float = 0.3
    trend_s: float = 0.1
    transient_s: float = 0.1              # waiting: nominal contact this long means it was a transient
    regress_frac: float = 0.05            # progress fallen back this far from its best: abnormal
    # Once contact was made: past the surface this far is astray, and no contact this long is
    # stalled. The privileged expert's first plan touched the Pivot box top 2.5 cm behind the end
    # face, and its way from that touch to the face took 0.9-1.3 s without contact (measured, 1 Hz
    # chunks; its table touch now is on the way to the face), so a stalled call can come while a
    # base is on that way (the expert then resumes it). The resumed expert needs up to 0.9 s to reach the face; at 0.8 and 1 s it came 0.05-0.1
    # s too late for the suite's 2 s no-contact rule (measured on a FAWAM v1 base).
    away_m: float = 0.04
    stall_s: float = 0.6
    handback_s: float = 0.5               # the expert's command fades into the base's over this
    handback_tangent_m: float = 0.006     # ... once the base runs within this of it along the surface
    hold_to_end: tuple[str, ...] = ("pivot_box",)

    def validate(self) -> None:
        super().validate()
        for name in ("trend_s", "transient_s", "regress_frac", "handback_s", "handback_tangent_m", "away_m", "stall_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RecoveryConfig.{name} must be positive, got {v}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["delay_s"], d["hold_to_end"] = list(self.delay_s), list(self.hold_to_end)
        d["operator"] = "recovery"
        return d


class RecoveryOperator(InterventionOperator):
    """On abnormal contact, after a reaction delay, the task's privileged force-feedback expert
    resumed from the state it finds drives the command; handed back smoothly or held to the end."""

    KINDS = RECOVERY_KINDS

    def __init__(self, env, config: RecoveryConfig | None = None, seed: int | None = None):
        super().__init__(env, config or RecoveryConfig(), seed=seed)
        if not isinstance(self.cfg, RecoveryConfig):
            raise TypeError(f"RecoveryOperator needs a RecoveryConfig, got {type(self.cfg).__name__}")

    def reset(self, info: dict | None = None) -> None:
        super().reset(info)
        self.expert = None
        self.weight = 0.0                  # the expert's share of the command (1 holding, fading on hand-back)
        self._peak = 0.0
        self._contact_phase = False           # the task has wanted a push (nominal force > 0) since the reset
        self._last_touch_t: float | None = None   # the last tick in contact (None: no contact yet)
        self._trend: deque = deque()          # (t_s, force N) of the last trend_s
        self._nominal_s = 0.0
        self._replan_t: float | None = None
        self.replans: list[dict] = []         # holding, the expert resumed again from the state now
        self._expert_cmd: np.ndarray | None = None
        self._base_cmd: np.ndarray | None = None

    @property
    def holds_to_end(self) -> bool:
        return self.env.task_name in self.cfg.hold_to_end

    # ---- what the operator sees --------------------------------------------------------------------
    def abnormal(self, force_n: float, rate_n_s: float = 0.0) -> str | None:
        kind = super().abnormal(force_n, rate_n_s)
        if kind is not None:
            return kind
        if self._peak - float(self.env.progress()) > self.cfg.regress_frac:
            return "regress"
        gap, normal = self.env.contact_gap()
        if self._contact_phase and self.band()[0] <= 0 and gap < -self.cfg.near_gap_m:
            return "lost"                   # past the surface once its contact phase began (Pivot: over the corner)
        if self._last_touch_t is None or float(self.env.nominal_force_n) <= 0:
            return None                     # no contact made yet, or no push wanted now
        if gap < -self.cfg.away_m:
            return "lost"                   # far past the surface (Pivot: drifting over the box top)
        coming = float(self.env.tool_velocity()[:3] @ normal) < -self.cfg.hover_speed_m_s
        if force_n < CONTACT_THRESHOLD_N and self.env.t_s - self._last_touch_t > self.cfg.stall_s and not coming:
            return "stalled"                # (a tool closing in on the surface is on its way back)
        return None

    def observe(self, info: dict) -> None:
        self._peak = max(self._peak, float(self.env.progress()))
        touched = np.asarray(info["wrench_t_s"])[np.asarray(info["contact_force_n"]) >= CONTACT_THRESHOLD_N]
        if touched.size and touched.max() > 0:
            self._last_touch_t = float(touched.max())
        # (its nominal force, not the band's lower edge: Pivot's band wants no push off the face)
        self._contact_phase |= float(self.env.nominal_force_n) > 0
        super().observe(info)
        if self.phase != HOLDING or self.expert is None:
            return
        # Holding, and the task is slipping away even so (the finger off the box, the box falling
        # back): after a reaction time the operator starts again from what they see now.
        kind = self.abnormal(self._force_n, 0.0)
        if kind not in ("lost", "regress"):
            self._replan_t = None
        elif self._replan_t is None:
            self._replan_t = self.env.t_s + float(self.rng.uniform(*self.cfg.delay_s))
        elif self.env.t_s >= self._replan_t - 1e-9:
            self.expert.resume(self.env.state_observation())
            self._peak = float(self.env.progress())
            self._replan_t = None
            self.replans.append({"t_s": float(self.env.t_s), "kind": kind})

    def _force_rate(self, forces: np.ndarray, times: np.ndarray) -> float:
        """The slope of a line through the force over the last `trend_s` (N/s)."""
        self._trend.extend(zip(times.tolist(), forces.tolist()))
        while self._trend and self._trend[0][0] < times[-1] - self.cfg.trend_s - 1e-9:
            self._trend.popleft()
        if len(self._trend) < 3:
            return super()._force_rate(forces, times)
        t, f = np.array(self._trend).T
        return float(np.polyfit(t - t[-1], f, 1)[0])

    def _transient_over(self, nominal_now: bool) -> bool:
        self._nominal_s = self._nominal_s + self.dt_s if nominal_now else 0.0
        if self._nominal_s < self.cfg.transient_s - 1e-9:
            return False
        self._nominal_s = 0.0
        return True

    def _calm(self, forces: np.ndarray) -> bool:
        if self.holds_to_end or self._expert_cmd is None:
            return False
        lo, hi = self.inner_band()
        gap, normal = self.env.contact_gap()
        delta = self._expert_cmd[:3] - self._base_cmd[:3]           # corrected - base (holding: w = 1)
        with_base = self._force_n + self.env.press_stiffness_n_per_m * float(delta @ normal)
        along = np.linalg.norm(delta - (delta @ normal) * normal)
        return bool(all(lo <= x <= hi for x in forces) and lo <= with_base <= hi
                    and along <= self.cfg.handback_tangent_m)

    # ---- the command ---------------------------------------------------------------------------------
    def correct(self, base_action) -> tuple[np.ndarray, int]:
        base = checked_base(base_action)
        t = self.env.t_s
        if self.phase == WAITING and t >= self._react_t - 1e-9:
            self._take_over(t)
        if not self.engaged:
            return base.copy(), 0
        cmd = np.asarray(self.expert.act(self.env.state_observation()), dtype=np.float64)
        step = self.dt_s / self.cfg.handback_s
        self.weight = min(1.0, self.weight + step) if self.phase == HOLDING else max(0.0, self.weight - step)
        self._expert_cmd, self._base_cmd = cmd, base
        if self.phase == EASING and self.weight <= 0.0:
            self._let_go(t)
            return base.copy(), 0
        return base + self.weight * (cmd - base), 1

    # ---- transitions ----------------------------------------------------------------------------------
    def _take_over(self, t: float) -> None:
        from fawam.sim import make_expert

        if self.expert is None or self.phase == WAITING:
            self.expert = make_expert(self.env.task_name, self.env, mode="privileged")
            self.expert.resume(self.env.state_observation())
        # Taking hold from idle: the expert's command from the first step (the resumed plan starts at
        # the held target, so that is no jump); from a hand-back under way, w climbs back.
        self.weight = 1.0 if self.phase == WAITING else self.weight
        self.phase = HOLDING
        self._calm_s = self._nominal_s = 0.0
        self.interventions.append({"onset_t_s": self._onset_t, "reaction_t_s": t, "kind": self._kind,
                                   "delay_s": t - self._onset_t, "end_t_s": None})

    def _let_go(self, t: float) -> None:
        super()._let_go(t)
        self.expert, self.weight = None, 0.0

    def summary(self) -> dict:
        return {**super().summary(), "replans": [dict(r) for r in self.replans]}


def operator_config(name: str) -> OperatorConfig:
    """The default config of the simulated operator called `name` (OPERATORS)."""
    if name == "recovery":
        return RecoveryConfig()
    if name == "press":
        return OperatorConfig()
    raise ValueError(f"unknown operator {name!r}; valid: {list(OPERATORS)}")


def operator_id(name: str = "recovery") -> str:
    """The content id of operator `name`: its default config, its revision (OPERATOR_REVISIONS) and,
    for the recovering operator, which drives the task's expert, the experts' plans
    (fawam.sim.EXPERT_PLANS). Intervention episodes record it, and a store, a corrector or a record
    made by another operator is not mixed with this one's."""
    import hashlib
    import json

    from fawam.sim import EXPERT_PLANS

    d = {"config": operator_config(name).to_dict(), "revision": OPERATOR_REVISIONS[name]}
    if name == "recovery":
        d["expert_plans"] = EXPERT_PLANS
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def make_operator(name: str, env, seed: int | None = None):
    """The simulated operator called `name` (OPERATORS) for `env`, with its default config."""
    cfg = operator_config(name)
    return RecoveryOperator(env, cfg, seed=seed) if name == "recovery" else InterventionOperator(env, cfg, seed=seed)
