"""The corrector interface the loop calls between chunks (paper Sec. 3.3, SPEC 5) and the gate.

    residual, gate = corrector.step(wrench_window_filtered,  # [H_f, 6] measured, filtered (H_f = 60, 0.5 s)
                                    wrench_pred_window,      # [H_f, 6] the predicted wrench at the same sample
                                                             #   times, or None (chunk without a wrench prediction)
                                    chunk_actions,           # [T, 6] the active chunk's base actions
                                    chunk_wrenches,          # [T, 6] its predicted wrenches, or None
                                    chunk_step,              # the chunk step about to execute
                                    proprio)                 # [12] wrist pose + velocity now
    # residual [H_r, 6]: row j is added to chunk step (chunk_step + j); gate: a float (a probability)

The loop hands over the whole chunk and the step: how far a corrector looks ahead (and how it
pads past the chunk's end, where the runtime holds the last action) is the corrector's business.

Alignment, as the data windows define it (fawam.data.windows): chunk action j (obtained from the
observation at time t_obs) is applied over [t_obs + j/30, t_obs + (j+1)/30); its predicted wrench
is the filtered wrench expected at t_obs + (j+1)/30. The predicted window holds, for each measured
sample, the active chunk's prediction interpolated linearly at that sample's time (clamped to the
chunk's first and last predictions; exactly W_j at a step's end); samples taken while no chunk
with a prediction was active hold the measured value itself (zero tracking error).

The gate (paper Eq. for a^cor): kappa = 1 iff gate > tau, and executed = base + kappa * residual.
With kappa = 0 the base command is passed through untouched (not base + 0 * residual: that is
not bit-exact for -0.0 and not finite for an inf residual).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Corrector(Protocol):
    def reset(self) -> None:
        """A new episode starts."""

    def step(self, wrench_window_filtered: np.ndarray, wrench_pred_window: np.ndarray | None,
             chunk_actions: np.ndarray, chunk_wrenches: np.ndarray | None, chunk_step: int,
             proprio: np.ndarray) -> tuple[np.ndarray, float]:
        ...


class NullCorrector:
    """Changes nothing: zero residual, gate 0. The base policy alone ("FAWAM w/o Res")."""

    def __init__(self, residual_steps: int = 10):
        self.residual_steps = int(residual_steps)

    def reset(self) -> None:
        pass

    def step(self, wrench_window_filtered, wrench_pred_window, chunk_actions, chunk_wrenches, chunk_step, proprio):
        return np.zeros((self.residual_steps, 6)), 0.0


def gate_fires(gate: float, tau: float) -> bool:
    """kappa_t = 1 iff g_t > tau (NaN never fires)."""
    return bool(gate > tau)


def apply_residual(base: np.ndarray, residual_row: np.ndarray | None) -> np.ndarray:
    """a^cor = a^base + kappa * delta with kappa folded in: None means kappa = 0 (base, bit for bit)."""
    if residual_row is None:
        return base
    return base + residual_row
