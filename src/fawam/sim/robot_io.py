"""A task environment behind the runtime's robot interface (SPEC 6; STYLE: the simulator
satisfies the runtime's robot interface without importing it).

`SimRobot` has the methods and attributes of `fawam.runtime.robot.Robot` structurally, so the
runtime drives the simulator exactly as it would drive a real arm: it commands a target wrist
pose, advances one wrench period (1/120 s = four 480 Hz physics steps, `env.tick`), reads the
new wrench sample, and asks for a rendered 30 Hz observation when it wants one. Time is
simulated: `advance` returns as soon as the physics has run (`realtime = False`), and the
runtime decides how much simulated time an inference costs (its latency-aware mode).

It keeps the tick records of the last 30 Hz action period: `status()` reports the true contact
force of each (privileged truth, which a command hook such as the simulated operator reads), and
`last_step()` gives them as `env.step`'s info (the 120 Hz wrench a recorder stores per frame).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fawam.suite import CONTROL_HZ, WRENCH_HZ, WRENCH_PER_CONTROL


@dataclass(frozen=True)
class WrenchSample:
    """One 120 Hz sensor sample: the fields of the runtime's `fawam.runtime.robot.WrenchSample`,
    one for one (the simulator may not import the runtime, which reads a sample by field name)."""

    t_s: float
    wrench_filtered: np.ndarray  # [6] tared + low-passed, sensor (wrist) frame, environment on tool
    wrench_raw: np.ndarray       # [6] as read: weight, bias and noise included
    proprio: np.ndarray          # [12] wrist pose [x, y, z, rx, ry, rz] (world) + velocity at t_s


class SimRobot:
    """Wraps a `ContactTaskEnv`; one `advance()` is one `env.tick(target)`."""

    realtime = False
    wrench_hz = WRENCH_HZ
    obs_hz = CONTROL_HZ

    def __init__(self, env):
        self.env = env.unwrapped
        self.workspace_lo = np.asarray(self.env.workspace_lo, dtype=np.float64).copy()
        self.workspace_hi = np.asarray(self.env.workspace_hi, dtype=np.float64).copy()
        self.task_name = self.env.task_name
        self._target = None
        self._sample = None
        self._tick: dict | None = None
        self._period: deque = deque(maxlen=WRENCH_PER_CONTROL)   # tick records of the last action period
        self.reset_info: dict | None = None

    # ---- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> dict:
        """Reset the task; the first sample is the tared free-air reading at t = 0."""
        _, info = self.env.reset(seed=seed, options=options)
        self.reset_info = info
        self._target = self.env.held_target()  # the reset pose is held
        self._tick = None
        self._period.clear()
        self._sample = WrenchSample(0.0, np.zeros(6), self.env.tare.offset.copy(), self.env.proprio().astype(np.float64))
        return info

    def close(self) -> None:
        self.env.close()

    # ---- streams -----------------------------------------------------------------------------
    def time_s(self) -> float:
        return float(self.env.t_s)

    def read_wrench(self) -> WrenchSample:
        """The latest sample (the one the last `advance` produced)."""
        return self._sample

    def observe(self) -> dict:
        """The 30 Hz observation now: images (if the env renders), wrench history, proprio, instruction."""
        return self.env.observation()

    # ---- commands ----------------------------------------------------------------------------
    def command(self, target_pose: np.ndarray) -> None:
        """Set the impedance controller's target wrist pose, held until the next command."""
        a = np.asarray(target_pose, dtype=np.float64)
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"SimRobot.command needs a finite [6] target pose, got {a!r}")
        self._target = a.copy()

    def advance(self) -> None:
        """Run one wrench period (1/120 s) holding the current target."""
        rec = self.env.tick(self._target)
        self._tick = rec
        self._period.append(rec)
        self._sample = WrenchSample(rec["t_s"], np.asarray(rec["wrench_filtered"], dtype=np.float64).copy(),
                                    np.asarray(rec["wrench_raw"], dtype=np.float64).copy(),
                                    self.env.proprio().astype(np.float64))

    def status(self) -> dict:
        """Episode status after the last tick; privileged contact truth for evaluation and for a
        command hook: the contact force (and its time) at each tick of the last action period."""
        rec = self._tick
        done = bool(rec is not None and (rec["terminated"] or rec["truncated"]))
        return {"done": done, "success": bool(self.env._success), "failure_reason": self.env._done_reason,
                "progress": float(self.env.progress()), "t_s": self.time_s(),
                "contact_force_n": float(rec["contact_force_n"]) if rec is not None else 0.0,
                "max_contact_force_n": float(self.env._max_contact_n),
                "period_t_s": [float(r["t_s"]) for r in self._period],
                "period_contact_force_n": [float(r["contact_force_n"]) for r in self._period]}

    def last_step(self) -> dict:
        """The last action period's ticks as `env.step`'s info: status, variation, and the 120 Hz
        wrench_t_s, wrench_raw, wrench_filtered [n, 6] and contact_force_n [n] (n <= 4: the period
        an episode ended in may be short, and the oldest ticks may be of the period before)."""
        e, ticks = self.env, list(self._period)
        return {"t_s": self.time_s(), "success": bool(e._success), "failure_reason": e._done_reason,
                "progress": float(e.progress()), "max_contact_force_n": float(e._max_contact_n),
                "variation": dict(e.variation), "perturbation": dict(e.perturbation) if e.config.perturbation else None,
                "wrench_t_s": np.array([r["t_s"] for r in ticks]),
                "wrench_raw": np.array([r["wrench_raw"] for r in ticks]).reshape(-1, 6),
                "wrench_filtered": np.array([r["wrench_filtered"] for r in ticks]).reshape(-1, 6),
                "contact_force_n": np.array([r["contact_force_n"] for r in ticks])}
