"""The safety layer between the policy (+ corrector) and the robot (SPEC 6).

Once per wrench period the loop hands it the newest sensor sample (`ingest`) and the command it
would like to send (`filter`); what comes out is what reaches the robot, and it is always a
finite [6] pose inside the workspace box. Before anything was commanded, "hold" means the
measured pose of the first valid sample; before even that is known the result is None (nothing
is sent and the robot keeps the target it holds). The rules, in priority order:

  1. sample_malformed / wrench_nonfinite   the newest sample has a wrong shape, a bad time or NaN/inf
                                          -> hold the last command sent
  2. wrench_stale                          no new sample for `stale_wrench_s` (50 ms)  -> hold
  3. wrench_limit                          |force| > max_force_n or |torque| > max_torque_nm in the
                                          newest filtered sample -> stop pushing and back off: the
                                          target jumps to the *measured* pose moved `backoff_m`
                                          along the measured force (environment on tool, so away
                                          from the surface), orientation kept, and is held for
                                          `backoff_hold_s`. This jump is exempt from rule 6: it
                                          brings the target to where the tool already is, which
                                          removes the spring force at once (the tool is moving
                                          away within a few ticks, well inside 50 ms).
                                          For `recover_s` after the hold, motion back against the
                                          measured force (towards the surface) is limited to
                                          `recover_step_m` per tick ("approach_limit"), so a policy
                                          that still pushes comes back slowly instead of striking.
  4. no_chunk                              the loop has no base command (no chunk yet, chunk used
                                          up, chunk rejected) -> hold
  5. command_nonfinite / command_malformed -> hold
  6. workspace, then step_limit            clip to [workspace_lo, workspace_hi]; then limit the
                                          change from the last command to `max_step_trans_m`
                                          (translation norm) and `max_step_rot_rad` (norm of the
                                          angle change) per tick, keeping the direction.

Plus `cap_residual`: each residual step's translation norm <= max_residual_trans_m (its part
along the measured contact force, a retreat from the contact, <= max_residual_retreat_m where
the filtered force is at least retreat_min_force_n) and rotation norm <= max_residual_rot_rad,
and `check_chunk` / `check_residual`, which reject policy and
corrector outputs that are not finite arrays of the right shape.

Holds and clips are logged when they start (`safety`) and end (`safety_clear`); every wrench
limit trigger is logged; per-reason onset and tick counts go into the rollout summary.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np

from fawam.runtime.robot import WrenchSample
from fawam.suite import rotation_matrix   # the robot interface's pose convention

HOLD_REASONS = ("sample_malformed", "wrench_nonfinite", "wrench_stale", "no_chunk", "command_nonfinite",
                "command_malformed")
REASONS = HOLD_REASONS + ("wrench_limit", "workspace", "step_limit", "approach_limit", "residual_cap",
                          "residual_rejected")
MAX_CHUNK_LEN = 10_000


@dataclass(frozen=True)
class SafetyConfig:
    max_step_trans_m: float = 0.004      # per 120 Hz tick: 0.48 m/s of target motion (the experts need <= 0.3)
    max_step_rot_rad: float = 0.02       # per tick: 2.4 rad/s (the experts need <= 1)
    max_force_n: float = 35.0            # filtered |force|; nominal contact in the suite is <= 16 N
    max_torque_nm: float = 3.0           # filtered |torque|; nominal <= 1.2 N m (Pivot Box)
    backoff_m: float = 0.01              # back-off target: measured pose + this far along the measured force
    backoff_hold_s: float = 0.25         # the back-off target is held this long, then the policy resumes
    recover_s: float = 1.0               # after the hold: approach against the measured force limited ...
    recover_step_m: float = 0.0005       # ... to this per tick (0.06 m/s)
    stale_wrench_s: float = 0.05         # no new sample for this long -> hold
    max_residual_trans_m: float = 0.066  # per residual step: 6.6 cm = 40 N at the suite's 600 N/m stiffness
    # ... except its part along the measured contact force (backing off the contact, which only
    # lowers that force), up to this: the recovering operator's Pivot corrections back the target
    # out of the box by up to 14 cm (p99) where a chunk policy's lies deep inside it.
    max_residual_retreat_m: float = 0.15
    retreat_min_force_n: float = 2.0      # ... where the filtered force says there is a contact
    max_residual_rot_rad: float = 0.1
    workspace_lo: tuple | None = None    # None: the robot's own bounds
    workspace_hi: tuple | None = None

    def validate(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.startswith("workspace"):
                if v is not None and (len(v) != 6 or not all(math.isfinite(x) for x in v)):
                    raise ValueError(f"SafetyConfig.{f.name} must be None or 6 finite numbers, got {v}")
            elif not (math.isfinite(v) and v > 0):
                raise ValueError(f"SafetyConfig.{f.name} must be a positive finite number, got {v}")

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("workspace_lo", "workspace_hi"):
            d[k] = None if d[k] is None else [float(x) for x in d[k]]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SafetyConfig":
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"unknown SafetyConfig keys {sorted(set(d) - known)}; valid: {sorted(known)}")
        d = dict(d)
        for k in ("workspace_lo", "workspace_hi"):
            if d.get(k) is not None:
                d[k] = tuple(float(x) for x in d[k])
        return cls(**d)


# ---- checks of what the robot, the policy and the corrector hand over ----------------------------

def _float_array(value, shape: tuple | None = None) -> np.ndarray | None:
    """float64 copy of `value`, or None if it is not numeric (or not of `shape`)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return None
    if shape is not None and a.shape != shape:
        return None
    return a


def check_sample(sample) -> tuple[WrenchSample | None, str | None]:
    """(checked sample: float64 copies, None) or (None, reason); `sample` is read by field name."""
    try:
        t = float(sample.t_s)
        parts = (sample.wrench_filtered, sample.wrench_raw, sample.proprio)
    except (AttributeError, TypeError, ValueError, OverflowError):
        return None, "sample_malformed"
    wf, wr, q = _float_array(parts[0], (6,)), _float_array(parts[1], (6,)), _float_array(parts[2], (12,))
    if wf is None or wr is None or q is None or not math.isfinite(t):
        return None, "sample_malformed"
    if not (np.isfinite(wf).all() and np.isfinite(wr).all()):
        return None, "wrench_nonfinite"
    if not np.isfinite(q).all():
        return None, "sample_malformed"
    return WrenchSample(t, wf, wr, q), None


def check_chunk(actions, wrenches) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """(actions [T, 6], wrenches [T, 6] or None, problem). A chunk with any non-finite action is
    rejected whole; a bad wrench prediction is dropped (problem names it, the actions stand)."""
    a = _float_array(actions)
    if a is None or a.ndim != 2 or a.shape[1] != 6 or not 1 <= a.shape[0] <= MAX_CHUNK_LEN:
        shape = None if a is None else a.shape
        return None, None, f"actions must be a [T, 6] array, got shape {shape}"
    if not np.all(np.isfinite(a)):
        return None, None, "actions contain NaN or inf"
    if wrenches is None:
        return a, None, None
    w = _float_array(wrenches)
    if w is None or w.shape != a.shape or not np.all(np.isfinite(w)):
        return a, None, "wrench prediction dropped: not a finite array shaped like the actions"
    return a, w, None


def check_residual(out) -> tuple[np.ndarray | None, float, str | None]:
    """A corrector's (residual [H_r, 6], gate) -> (residual, gate, problem)."""
    try:
        residual, gate = out
        gate = float(gate)
    except (TypeError, ValueError, OverflowError):
        return None, float("nan"), "corrector output must be (residual [H_r, 6], gate float)"
    r = _float_array(residual)
    if r is None or r.ndim != 2 or r.shape[1] != 6 or not 1 <= r.shape[0] <= MAX_CHUNK_LEN:
        return None, gate, f"residual must be [H_r, 6], got shape {None if r is None else r.shape}"
    if not np.all(np.isfinite(r)):
        return None, gate, "residual contains NaN or inf"
    if not math.isfinite(gate):
        return None, gate, "gate is not finite"
    return r, gate, None


def _limit_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    n = math.hypot(*v)
    if n <= limit:
        return v, False
    return v * (limit / n), True


# ---- the layer ----------------------------------------------------------------------------------

class SafetyLayer:
    """Stateful filter; `emit(kind, reason=..., response=..., **details)` receives its events."""

    def __init__(self, config: SafetyConfig, workspace_lo, workspace_hi,
                 emit: Callable[..., None] | None = None):
        config.validate()
        self.config = config
        lo = np.asarray(config.workspace_lo if config.workspace_lo is not None else workspace_lo, dtype=np.float64)
        hi = np.asarray(config.workspace_hi if config.workspace_hi is not None else workspace_hi, dtype=np.float64)
        if lo.shape != (6,) or hi.shape != (6,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) \
                or np.any(lo > hi):
            raise ValueError(f"workspace bounds must be finite [6] arrays with lo <= hi, got {lo}, {hi}")
        self.lo, self.hi = lo, hi
        self.emit = emit or (lambda *a, **k: None)
        self.reset()

    def reset(self) -> None:
        self.last_command: np.ndarray | None = None
        self.sample: WrenchSample | None = None      # newest valid sample
        self.sample_problem: str | None = None   # problem of the newest read, if any
        self.backoff_target: np.ndarray | None = None
        self.backoff_until_s = -math.inf
        self.push_dir = np.zeros(3)                # measured force direction (world) of the last trip
        self.recover_until_s = -math.inf
        self._active: dict[str, int] = {}        # reason -> ticks it has been active
        self.counts = {r: {"onsets": 0, "ticks": 0} for r in REASONS}

    # ---- inputs ----------------------------------------------------------------------------
    def ingest(self, raw_sample) -> WrenchSample | None:
        """Check the newest read; returns it if it is a new valid sample (else None)."""
        s, problem = check_sample(raw_sample)
        self.sample_problem = problem
        if s is None:
            return None
        if self.sample is not None and s.t_s <= self.sample.t_s:
            return None  # the same sample again (or time ran back): not new; staleness counts from the last new one
        self.sample = s
        if self.last_command is None:  # nothing commanded yet: holding means staying where the robot is
            self.last_command = np.clip(s.proprio[:6], self.lo, self.hi)
        return s

    def wrench_ok(self, now_s: float) -> bool:
        """A fresh, valid sample is in hand (the corrector may run)."""
        return self.sample_problem is None and self.sample is not None and not self._stale(now_s)

    def _stale(self, now_s: float) -> bool:
        return now_s - self.sample.t_s >= self.config.stale_wrench_s - 1e-9

    # ---- residual cap ------------------------------------------------------------------------
    def cap_residual(self, residual: np.ndarray) -> tuple[np.ndarray, bool]:
        """Scale each step's translation and rotation parts to the caps; (capped, whether any was).
        In contact, a translation's part along the measured force (environment on tool: away from
        the surface) has its own, larger cap; the rest keeps the push cap."""
        c = self.config
        out, any_capped = residual.copy(), False
        away = self._contact_direction()
        for j in range(len(out)):
            t = out[j, :3]
            back = max(float(t @ away), 0.0) if away is not None else 0.0
            rest, a = _limit_norm(t - back * away if back > 0 else t, c.max_residual_trans_m)
            out[j, :3] = rest + min(back, c.max_residual_retreat_m) * away if back > 0 else rest
            out[j, 3:], b = _limit_norm(out[j, 3:], c.max_residual_rot_rad)
            any_capped |= a or b or back > c.max_residual_retreat_m
        return out, any_capped

    def _contact_direction(self) -> np.ndarray | None:
        """Unit direction (world) of the newest filtered force, environment on tool; None below
        retreat_min_force_n (no contact to back off from)."""
        s = self.sample
        if s is None:
            return None
        f = rotation_matrix(s.proprio[3:6]) @ np.asarray(s.wrench_filtered[:3], dtype=np.float64)
        n = float(np.linalg.norm(f))
        return f / n if n >= self.config.retreat_min_force_n else None

    def note(self, reason: str, response: str, **details) -> None:
        """A one-off event (residual cap, rejected residual) counted and logged."""
        self.counts[reason]["onsets"] += 1
        self.counts[reason]["ticks"] += 1
        self.emit("safety", reason=reason, response=response, **details)

    # ---- the filter ---------------------------------------------------------------------------
    def filter(self, proposed, now_s: float) -> np.ndarray | None:
        """The command to send this tick, given the loop's proposal (None = no base command)."""
        cfg, reasons, details = self.config, [], {}
        hold = self.last_command
        cmd = None
        if self.sample_problem is not None:
            reasons.append(self.sample_problem)
            cmd = hold
        elif self.sample is None:
            reasons.append("sample_malformed")
            cmd = hold
        elif self._stale(now_s):
            reasons.append("wrench_stale")
            details["age_s"] = now_s - self.sample.t_s
            cmd = hold
        else:
            cmd = self._contact_or_policy(proposed, now_s, reasons, details)
        if cmd is None:
            self._account(reasons, details)
            return None
        if not np.isfinite(cmd).all():  # cannot happen by construction; the contract is absolute
            cmd = hold
            if cmd is None:
                self._account(reasons, details)
                return None
        cmd = np.minimum(np.maximum(cmd, self.lo), self.hi)
        self.last_command = cmd.copy()
        self._account(reasons, details)
        return cmd

    def _contact_or_policy(self, proposed, now_s, reasons, details) -> np.ndarray | None:
        cfg, s = self.config, self.sample
        pose = np.clip(s.proprio[:6], self.lo, self.hi)
        if now_s < self.backoff_until_s:
            reasons.append("wrench_limit")
            return self.backoff_target
        force, torque = s.wrench_filtered[:3], s.wrench_filtered[3:]
        f_n, t_nm = math.hypot(*force), math.hypot(*torque)  # hypot: no overflow for absurd readings
        if f_n > cfg.max_force_n or t_nm > cfg.max_torque_nm:
            f_world = rotation_matrix(s.proprio[3:6]) @ (force / max(f_n, 1e-12))
            n = math.hypot(*f_world)
            direction = f_world / n if f_n > 1e-6 and n > 0 else np.zeros(3)
            target = pose.copy()
            target[:3] += cfg.backoff_m * direction
            target = np.clip(target, self.lo, self.hi)
            self.backoff_target, self.backoff_until_s = target, now_s + cfg.backoff_hold_s
            self.push_dir, self.recover_until_s = direction, now_s + cfg.backoff_hold_s + cfg.recover_s
            reasons.append("wrench_limit")
            self.counts["wrench_limit"]["onsets"] += 1
            self.emit("safety", reason="wrench_limit", response="backoff", force_n=f_n, torque_nm=t_nm,
                      limit_force_n=cfg.max_force_n, limit_torque_nm=cfg.max_torque_nm, direction_world=direction,
                      measured_pose=s.proprio[:6], target=target, hold_s=cfg.backoff_hold_s)
            return target
        ref = self.last_command if self.last_command is not None else pose
        if proposed is None:
            reasons.append("no_chunk")
            return self.last_command
        p = _float_array(proposed, (6,))
        if p is None:
            reasons.append("command_malformed")
            return self.last_command
        if not np.isfinite(p).all():
            reasons.append("command_nonfinite")
            return self.last_command
        c = np.minimum(np.maximum(p, self.lo), self.hi)
        if (c != p).any():
            reasons.append("workspace")
        d_trans, lim_t = _limit_norm(c[:3] - ref[:3], cfg.max_step_trans_m)
        d_rot, lim_r = _limit_norm(c[3:] - ref[3:], cfg.max_step_rot_rad)
        if lim_t or lim_r:
            reasons.append("step_limit")
        toward = -float(d_trans @ self.push_dir)  # motion back against the last trip's force
        if now_s < self.recover_until_s and toward > cfg.recover_step_m:
            reasons.append("approach_limit")
            d_trans = d_trans + (toward - cfg.recover_step_m) * self.push_dir
        return np.concatenate([ref[:3] + d_trans, ref[3:] + d_rot])

    def _account(self, reasons: list[str], details: dict) -> None:
        now = set(reasons)
        for r in now:
            self.counts[r]["ticks"] += 1
            if r not in self._active:
                self._active[r] = 0
                if r != "wrench_limit":  # each trigger is logged where it fires
                    self.counts[r]["onsets"] += 1
                    response = "hold" if r in HOLD_REASONS else ("clip" if r == "workspace" else "rate_limit")
                    self.emit("safety", reason=r, response=response, **details)
            self._active[r] += 1
        for r in [r for r in self._active if r not in now]:
            self.emit("safety_clear", reason=r, ticks=self._active.pop(r))
