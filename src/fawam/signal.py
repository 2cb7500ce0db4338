"""Wrench signal conditioning shared by the simulator, the data pipeline and the runtime.

A real wrist F/T sensor reads the tool's weight, a bias that drifts slowly, and noise. The
pipeline (SPEC section 3) tares at episode start and low-passes causally with a 2nd-order
Butterworth at 10 Hz. The filter keeps its state between calls, so filtering a stream sample
by sample online gives exactly what `scipy.signal.sosfilt` gives offline on the whole stream.
"""

from __future__ import annotations

import numpy as np
from scipy import signal as sps

from fawam.suite import WRENCH_HZ

FILTER_CUTOFF_HZ = 10.0
FILTER_ORDER = 2


def butterworth_sos(cutoff_hz: float = FILTER_CUTOFF_HZ, fs_hz: float = WRENCH_HZ,
                    order: int = FILTER_ORDER) -> np.ndarray:
    """Second-order sections of the causal low-pass used everywhere in the project."""
    if not 0.0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"cutoff_hz={cutoff_hz} must lie in (0, fs_hz/2={fs_hz / 2})")
    return sps.butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")


class WrenchFilter:
    """Causal Butterworth low-pass over [N, C] samples with state kept across calls.

    The state starts at zero, i.e. the filter assumes the (tared) signal was zero before the
    first sample: that is what taring in free air makes true, and what `sosfilt` assumes.
    """

    def __init__(self, channels: int = 6, cutoff_hz: float = FILTER_CUTOFF_HZ,
                 fs_hz: float = WRENCH_HZ, order: int = FILTER_ORDER):
        self.sos = butterworth_sos(cutoff_hz, fs_hz, order)
        self.channels = channels
        self.cutoff_hz, self.fs_hz, self.order = cutoff_hz, fs_hz, order
        self.reset()

    def reset(self) -> None:
        self._zi = np.zeros((self.sos.shape[0], 2, self.channels))  # [sections, 2, C]

    def _one(self, x: np.ndarray) -> np.ndarray:
        """One sample [C]: sosfilt's transposed direct form II recurrence, the same products and
        sums in the same order (so bit for bit its result, tests/test_signal.py), without its
        per-call overhead (a fifth of a simulated wrench tick)."""
        zi = self._zi
        for s, (b0, b1, b2, _, a1, a2) in enumerate(self.sos.tolist()):
            y = b0 * x + zi[s, 0]
            zi[s, 0] = b1 * x - a1 * y + zi[s, 1]
            zi[s, 1] = b2 * x - a2 * y
            x = y
        return x

    def __call__(self, samples: np.ndarray) -> np.ndarray:
        x = np.asarray(samples, dtype=np.float64)
        single = x.ndim == 1
        x = x.reshape(-1, self.channels)  # [N, C]
        if not np.all(np.isfinite(x)):
            raise ValueError("WrenchFilter: non-finite wrench sample; refusing to corrupt the filter state")
        if single:
            return self._one(x[0])
        y, self._zi = sps.sosfilt(self.sos, x, axis=0, zi=self._zi)
        return y

    def state_dict(self) -> dict:
        return {"zi": self._zi.copy()}

    def load_state_dict(self, state: dict) -> None:
        self._zi = np.array(state["zi"], dtype=np.float64)


class Tare:
    """Offset removal: averages free-air samples at episode start and subtracts them after."""

    def __init__(self, channels: int = 6):
        self.channels = channels
        self.offset = np.zeros(channels)

    def fit(self, samples: np.ndarray) -> np.ndarray:
        x = np.asarray(samples, dtype=np.float64).reshape(-1, self.channels)
        if len(x) == 0 or not np.all(np.isfinite(x)):
            raise ValueError("Tare.fit needs at least one finite sample")
        self.offset = x.mean(axis=0)
        return self.offset

    def __call__(self, samples: np.ndarray) -> np.ndarray:
        return np.asarray(samples, dtype=np.float64) - self.offset
