"""The loop's sensing (SPEC 6): the 120 Hz window of checked samples and, aligned to it, the
active chunk's predicted wrench.

    sensing = Sensing(window=60)
    sensing.push(sample, chunk_wrenches, steps_since_obs)   # each new sample the safety layer accepts
    sensing.window()                  # [H_f, 6] filtered wrench, oldest first: obs["wrench"], the corrector
    sensing.window(predicted=True)    # [H_f, 6] the prediction at each of those samples' times
    sensing.corrector_inputs(actions, wrenches, step)   # the one place a CorrectorInputs is built

This window is the one the runtime's observation carries (it replaces the robot's own obs["wrench"],
so a policy on hardware and in simulation reads the same thing) and the one the corrector reads.
Before the first samples it holds zeros, as the simulator's obs["wrench"] does.

Prediction alignment (fawam.runtime.corrector): chunk action j, computed from the observation at
t_obs, runs over [t_obs + j/30, t_obs + (j+1)/30) and W_j is the wrench expected at its end. A
sample taken `steps_since_obs` action periods after t_obs is given the prediction interpolated
linearly there, clamped to the chunk's first and last rows (`predicted_wrench`); with no chunk
prediction active, the measured value itself (zero tracking error). The loop measures
`steps_since_obs` on its clock: whole ticks in simulation, so that at a step's end it is exactly
j + 1 and the prediction W_j bit for bit, as training reads it from the recorded chunk.
"""

from __future__ import annotations

import numpy as np

from fawam.runtime.corrector import CorrectorInputs
from fawam.runtime.robot import WrenchSample


def predicted_wrench(wrenches: np.ndarray, steps_since_obs: float) -> np.ndarray:
    """A chunk's predicted wrench `steps_since_obs` action periods after its observation: W_j at
    j + 1 periods, linear in between, clamped at both ends. # [6]"""
    x = float(np.clip(steps_since_obs - 1.0, 0.0, len(wrenches) - 1))
    j = int(np.floor(x))
    f = x - j
    if j >= len(wrenches) - 1 or f == 0.0:
        return wrenches[j]
    return (1.0 - f) * wrenches[j] + f * wrenches[j + 1]


class Sensing:
    """Ring buffers of the last `window` samples: measured filtered wrench and its prediction."""

    def __init__(self, window: int):
        self.size = int(window)
        self.reset()

    def reset(self) -> None:
        self._measured, self._predicted, self._pos = np.zeros((self.size, 6)), np.zeros((self.size, 6)), 0
        self.sample: WrenchSample | None = None     # the newest sample pushed

    def push(self, sample: WrenchSample, chunk_wrenches: np.ndarray | None = None,
             steps_since_obs: float = 0.0) -> None:
        """Append a new sample; `chunk_wrenches` [T, 6]: the active chunk's prediction, if any."""
        i = self._pos
        self._measured[i] = sample.wrench_filtered
        self._predicted[i] = sample.wrench_filtered if chunk_wrenches is None else \
            predicted_wrench(chunk_wrenches, steps_since_obs)
        self._pos = (i + 1) % self.size
        self.sample = sample

    def window(self, predicted: bool = False) -> np.ndarray:
        """The last H_f samples, oldest first. # [H_f, 6]"""
        ring, i = (self._predicted if predicted else self._measured), self._pos
        return np.concatenate([ring[i:], ring[:i]])

    def corrector_inputs(self, chunk_actions: np.ndarray, chunk_wrenches: np.ndarray | None,
                         chunk_step: int) -> CorrectorInputs:
        """The corrector's inputs now: the windows, the active chunk at `chunk_step`, the newest proprio."""
        return CorrectorInputs(self.window(), self.window(predicted=True) if chunk_wrenches is not None else None,
                               chunk_actions, chunk_wrenches, chunk_step, self.sample.proprio.copy())
