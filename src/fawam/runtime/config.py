"""The runtime's rates, modes and deadlines (SPEC 6): what a rollout of `fawam.runtime.ControlLoop`
runs at, saved with every rollout's event log and summary.

Chunk deadline. A chunk not in `deadline_s` after its request is missing (fawam.runtime.timing):
the robot holds as for any missing chunk, the miss is logged, and the result, should it come
later, is discarded. The default is the later of the next request (`period_s`) and the end of the
chunk's own actions (`chunk_len / action_hz`), plus half a second of grace for a loaded machine:
1.5 s at the default 1 Hz, 30-action chunks. It is counted on the loop clock (robot seconds;
simulated seconds in latency-aware mode, which charges inference to them). In the ideal simulated
mode inference is free in simulated time, so the deadline is wall time there: `ideal_deadline_s`,
60 s by default, far above any legitimate chunk on a CPU yet a bound on a hung model.
`max_missed_deadlines` missed deadlines in a row end the rollout with the error "policy_hung".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from fawam.suite import CHUNK_LEN

DEADLINE_GRACE_S = 0.5     # the default deadline's margin over the chunk period / horizon


@dataclass(frozen=True)
class RuntimeConfig:
    corrector_hz: float = 10.0          # the paper's 10 Hz; any divisor of the wrench rate up to it
    obs_hz: float = 30.0                # cameras + proprio
    action_hz: float = 30.0             # rate of the chunk's actions
    chunk_len: int = CHUNK_LEN          # T: actions per chunk (1 s at 30 Hz; fawam.suite)
    chunk_period_s: float | None = None  # time between chunk requests; None = chunk_len / action_hz
    tau: float = 0.8                    # gate threshold: kappa = 1 iff gate > tau
    latency_aware: bool = False         # simulated robots: inference costs its measured wall time
    wrench_window: int = 60             # H_f: filtered samples handed to the corrector (0.5 s)
    record_trace: bool = False          # keep per-tick arrays (tests, plots); the event log is always kept
    chunk_deadline_s: float | None = None  # loop seconds from a request; None = max(period, horizon) + 0.5 s
    ideal_deadline_s: float = 60.0      # wall seconds, the ideal simulated mode's deadline
    max_missed_deadlines: int = 3       # consecutive missed deadlines that end the rollout ("policy_hung")
    splice_blend_steps: int = 0         # a variant: fade a new chunk in from the last command (runtime.splice)

    @property
    def period_s(self) -> float:
        return self.chunk_period_s if self.chunk_period_s is not None else self.chunk_len / self.action_hz

    @property
    def deadline_s(self) -> float:
        """Loop seconds from a chunk's request after which it is missing (see the module doc)."""
        if self.chunk_deadline_s is not None:
            return self.chunk_deadline_s
        return max(self.period_s, self.chunk_len / self.action_hz) + DEADLINE_GRACE_S

    def ticks(self, wrench_hz: float) -> dict[str, int]:
        """Ticks per observation / action / corrector call / chunk request; raises if not whole."""
        self.validate()
        out = {}
        for name, hz_or_s, per in (("obs", self.obs_hz, True), ("action", self.action_hz, True),
                                   ("corrector", self.corrector_hz, True), ("chunk", self.period_s, False)):
            n = wrench_hz / hz_or_s if per else wrench_hz * hz_or_s
            if abs(n - round(n)) > 1e-9 or round(n) < 1:
                what = f"{name} rate {hz_or_s} Hz" if per else f"chunk period {hz_or_s} s"
                raise ValueError(f"{what} is not a whole number (>= 1) of {wrench_hz} Hz wrench ticks")
            out[name] = int(round(n))
        if out["obs"] != out["action"]:
            raise ValueError(f"obs_hz {self.obs_hz} and action_hz {self.action_hz} must be equal (one action per frame)")
        return out

    def validate(self) -> None:
        for name in ("corrector_hz", "obs_hz", "action_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RuntimeConfig.{name} must be positive, got {v}")
        if self.chunk_len < 1 or self.wrench_window < 1:
            raise ValueError("RuntimeConfig.chunk_len and wrench_window must be >= 1")
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"RuntimeConfig.chunk_period_s must be positive, got {self.chunk_period_s}")
        if not np.isfinite(self.tau):
            raise ValueError(f"RuntimeConfig.tau must be finite, got {self.tau}")
        for name, v in (("chunk_deadline_s", self.deadline_s), ("ideal_deadline_s", self.ideal_deadline_s)):
            if not (v is not None and np.isfinite(v) and v > 0):
                raise ValueError(f"RuntimeConfig.{name} must be a positive number of seconds, got {v}")
        if isinstance(self.splice_blend_steps, bool) or not isinstance(self.splice_blend_steps, int) \
                or self.splice_blend_steps < 0:
            raise ValueError(f"RuntimeConfig.splice_blend_steps must be an int >= 0, got {self.splice_blend_steps!r}")
        if isinstance(self.max_missed_deadlines, bool) or not isinstance(self.max_missed_deadlines, int) \
                or self.max_missed_deadlines < 1:
            raise ValueError(f"RuntimeConfig.max_missed_deadlines must be an int >= 1, "
                             f"got {self.max_missed_deadlines!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RuntimeConfig":
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"unknown RuntimeConfig keys {sorted(set(d) - known)}; valid: {sorted(known)}")
        return cls(**d)
