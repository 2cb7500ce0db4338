"""A scripted chunk policy that traces a square of wrist targets, and what its rollout measured:
the hardware-free check of the Franka robot under the runtime (tests/test_franka_loopback.py,
benchmarks/bench_franka_loopback.py).

    policy = SquarePolicy(side_m=0.04, speed_m_s=0.04, dwell_s=0.5)
    rollout = ControlLoop(robot, policy, config=RuntimeConfig(record_trace=True)).run(duration_s=policy.duration_s)
    square_metrics(rollout.trace, policy, robot.tick_wall_s)   # tracking error, lag, loop period

The square lies in the horizontal plane through the first observed wrist pose (+x, then +y, -x,
-y), orientation held; each side is driven at constant speed, then its corner is held `dwell_s`.
"""

from __future__ import annotations

import time

import numpy as np


class SquarePolicy:
    def __init__(self, side_m: float = 0.04, speed_m_s: float = 0.04, dwell_s: float = 0.5, chunk_len: int = 30,
                 action_hz: float = 30.0):
        self.side_m, self.speed_m_s, self.dwell_s = side_m, speed_m_s, dwell_s
        self.chunk_len, self.action_hz = chunk_len, action_hz
        self.leg_s = side_m / speed_m_s
        self.duration_s = 4 * (self.leg_s + dwell_s) + 0.5
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.t0, self.start = None, None

    def corners(self) -> np.ndarray:
        d = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=np.float64) * self.side_m
        return np.array([self.start[:3] + [dx, dy, 0.0] for dx, dy in d])

    def target(self, t: float) -> np.ndarray:
        """The wrist target at `t` seconds after the first chunk's observation."""
        c, per = self.corners(), self.leg_s + self.dwell_s
        leg = int(min(max(t, 0.0) // per, 3))
        f = float(np.clip((t - leg * per) / self.leg_s, 0.0, 1.0))
        out = self.start.copy()
        out[:3] = c[leg] + f * (c[leg + 1] - c[leg])
        return out

    def predict_chunk(self, obs):
        now = time.monotonic()
        if self.t0 is None:
            self.t0, self.start = now, np.asarray(obs["proprio"][:6], dtype=np.float64).copy()
        ts = now - self.t0 + np.arange(self.chunk_len) / self.action_hz
        return np.array([self.target(t) for t in ts]), None


def _path_distance(p: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Distance of each point [N, 3] to the closed polygon through `corners` [5, 3]."""
    best = np.full(len(p), np.inf)
    for a, b in zip(corners[:-1], corners[1:]):
        ab = b - a
        f = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + f[:, None] * ab), axis=1))
    return best


def square_metrics(trace: dict, policy: SquarePolicy, tick_wall_s, hz: float = 120.0) -> dict:
    """Tracking (mm), command-to-state lag (ms) and loop period (ms) of a square rollout's trace."""
    cmd, meas = np.asarray(trace["command"])[:, :3], np.asarray(trace["proprio"])[:, :3]
    ok = np.isfinite(cmd).all(axis=1) & np.isfinite(meas).all(axis=1)
    cmd, meas = cmd[ok], meas[ok]
    corners = policy.corners()
    path = _path_distance(meas, corners) * 1e3
    err = np.linalg.norm(meas - cmd, axis=1) * 1e3
    # Lag: the shift of the commanded trajectory that best explains the measured one.
    shifts = np.arange(0, int(0.5 * hz))
    rms = [np.sqrt(np.mean(np.sum((meas[s:] - cmd[:len(cmd) - s]) ** 2, axis=1))) for s in shifts]
    lag = int(shifts[int(np.argmin(rms))])
    # Settled corner error: at the end of each dwell, the measured position against the corner.
    per = policy.leg_s + policy.dwell_s
    t_cmd = np.asarray(trace["t_s"])[ok]
    first = np.argmax(np.linalg.norm(cmd - cmd[0], axis=1) > 1e-9) - 1   # the first tick the square moved
    corner_err = []
    for i in range(1, 5):
        k = int(np.searchsorted(t_cmd, t_cmd[max(first, 0)] + i * per - 1.0 / hz))
        if k < len(meas):
            corner_err.append(float(np.linalg.norm(meas[k] - corners[i]) * 1e3))
    period = np.diff(np.asarray(tick_wall_s)) * 1e3
    dev = np.abs(period - 1e3 / hz)
    return {"path_error_mm": {"rms": float(np.sqrt(np.mean(path ** 2))), "max": float(path.max())},
            "target_error_mm": {"rms": float(np.sqrt(np.mean(err ** 2))), "max": float(err.max())},
            "corner_error_mm": corner_err, "lag_ms": 1e3 * lag / hz, "lag_rms_mm": float(min(rms) * 1e3),
            "period_ms": {"p50": float(np.percentile(period, 50)), "p99": float(np.percentile(period, 99)),
                          "max": float(period.max())},
            "period_jitter_ms": {"p50": float(np.percentile(dev, 50)), "p99": float(np.percentile(dev, 99))},
            "ticks": int(len(period) + 1)}
