"""A task environment behind the runtime's robot interface (SPEC 6; STYLE: the simulator
satisfies the runtime's robot interface without importing it).

`SimRobot` has the methods and attributes of `fawam.runtime.robot.Robot` structurally, so the
runtime drives the simulator exactly as it would drive a real arm: it commands a target wrist
pose, advances one wrench period (1/120 s = four 480 Hz physics steps, `env.tick`), reads the
new wrench sample, and asks for a rendered 30 Hz observation when it wants one. Time is
simulated: `advance` returns as soon as the physics has run (`realtime = False`), and the
runtime decides how much simulated time an inference costs (its latency-aware mode).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fawam.suite import CONTROL_HZ, WRENCH_HZ


@dataclass(frozen=True)
class WrenchSample:
    """One 120 Hz sensor sample, as the runtime reads it."""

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

    # ---- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> dict:
        """Reset the task; the first sample is the tared free-air reading at t = 0."""
        _, info = self.env.reset(seed=seed, options=options)
        self._target = self.env.data.ctrl[:6].astype(np.float64).copy()  # the reset pose is held
        self._tick = None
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
        self._sample = WrenchSample(rec["t_s"], np.asarray(rec["wrench_filtered"], dtype=np.float64).copy(),
                                    np.asarray(rec["wrench_raw"], dtype=np.float64).copy(),
                                    self.env.proprio().astype(np.float64))

    def status(self) -> dict:
        """Episode status after the last tick; privileged contact truth for evaluation."""
        rec = self._tick
        done = bool(rec is not None and (rec["terminated"] or rec["truncated"]))
        return {"done": done, "success": bool(self.env._success), "failure_reason": self.env._done_reason,
                "progress": float(self.env.progress()), "t_s": self.time_s(),
                "contact_force_n": float(rec["contact_force_n"]) if rec is not None else 0.0,
                "max_contact_force_n": float(self.env._max_contact_n)}
