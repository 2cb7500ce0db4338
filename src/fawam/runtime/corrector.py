"""The corrector interface the loop calls between chunks (paper Sec. 3.3, SPEC 5) and the gate.

    residual, gate = corrector.step(inputs)   # CorrectorInputs: what the corrector reads, by name
    # residual [H_r, 6]: row j is added to chunk step (inputs.chunk_step + j); gate: a float (a probability)

The loop builds the inputs in one place (fawam.runtime.sensing.Sensing.corrector_inputs); training
builds the same dataclass from the recorded frames (fawam.train.residual). A corrector reads its
fields by name, so one living below the runtime (fawam.policies) needs no runtime import.

The loop hands over the whole chunk and the step: how far a corrector looks ahead (and how it
pads past the chunk's end, where the runtime holds the last action) is the corrector's business.

Alignment, as the data windows define it (fawam.data.windows): chunk action j (obtained from the
observation at time t_obs) is applied over [t_obs + j/30, t_obs + (j+1)/30); its predicted wrench
is the filtered wrench expected at t_obs + (j+1)/30. The predicted window holds, for each measured
sample, the active chunk's prediction interpolated linearly at that sample's time (clamped to the
chunk's first and last predictions; exactly W_j at a step's end); samples taken while no chunk
with a prediction was active hold the measured value itself (zero tracking error).

`call_corrector` is the loop's guarded call: a corrector that raises or returns a malformed
output is ignored (the base policy runs on), a fired gate's residual is capped by the safety layer.

The gate (paper Eq. for a^cor): kappa = 1 iff gate > tau, and executed = base + kappa * residual.
With kappa = 0 the base command is passed through untouched (not base + 0 * residual: that is
not bit-exact for -0.0 and not finite for an inf residual).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from fawam.runtime.safety import SafetyLayer, check_residual


@dataclass(frozen=True)
class CorrectorInputs:
    """One corrector call's inputs."""

    wrench_window: np.ndarray              # [H_f, 6] measured, filtered, newest last (H_f = 60, 0.5 s)
    wrench_pred_window: np.ndarray | None  # [H_f, 6] the predicted wrench at the same sample times, or
                                           #   None (a chunk without a wrench prediction)
    chunk_actions: np.ndarray              # [T, 6] the active chunk's base actions (read-only)
    chunk_wrenches: np.ndarray | None      # [T, 6] its predicted wrenches, or None
    chunk_step: int                        # the chunk step about to execute
    proprio: np.ndarray                    # [12] wrist pose + velocity now


@dataclass
class Residual:
    """A corrector call's residual, as the loop applies it: to the chunk it corrected only."""

    chunk_id: int
    step: int                      # chunk step of the corrector call: row j applies to step + j
    rows: np.ndarray | None        # [H_r, 6] as applied (capped), None when the gate did not fire

    def row(self, chunk_id: int, step: int) -> np.ndarray | None:
        """The row for `step` of chunk `chunk_id`, if this residual covers it."""
        if self.rows is None or chunk_id != self.chunk_id or not 0 <= step - self.step < len(self.rows):
            return None
        return self.rows[step - self.step]


@runtime_checkable
class Corrector(Protocol):
    def reset(self) -> None:
        """A new episode starts."""

    def step(self, inputs: CorrectorInputs) -> tuple[np.ndarray, float]:
        ...


class NullCorrector:
    """Changes nothing: zero residual, gate 0. The base policy alone ("FAWAM w/o Res")."""

    def __init__(self, residual_steps: int = 10):
        self.residual_steps = int(residual_steps)

    def reset(self) -> None:
        pass

    def step(self, inputs: CorrectorInputs) -> tuple[np.ndarray, float]:
        return np.zeros((self.residual_steps, 6)), 0.0


def gate_fires(gate: float, tau: float) -> bool:
    """kappa_t = 1 iff g_t > tau (NaN never fires)."""
    return bool(gate > tau)


def apply_residual(base: np.ndarray, residual_row: np.ndarray | None) -> np.ndarray:
    """a^cor = a^base + kappa * delta with kappa folded in: None means kappa = 0 (base, bit for bit)."""
    if residual_row is None:
        return base
    return base + residual_row


def call_corrector(corrector, inputs: CorrectorInputs, tau: float,
                   safety: SafetyLayer) -> tuple[np.ndarray | None, dict]:
    """One guarded call: (the residual as applied, capped; None unless the gate fired on a valid
    output, the `corrector` event's fields: gate, kappa, norms, call_s, and the problem if rejected)."""
    t0 = time.perf_counter()
    try:
        out = corrector.step(inputs)
    except Exception as e:  # noqa: BLE001 - a failing corrector must leave the base policy running
        out, err = None, f"{type(e).__name__}: {e}"
    else:
        err = None
    call_s = time.perf_counter() - t0
    rows, gate, problem = check_residual(out) if err is None else (None, float("nan"), err)
    if problem is not None:
        safety.note("residual_rejected", "ignore", problem=problem)
        return None, {"gate": gate, "kappa": 0, "residual_norm": None, "call_s": call_s, "problem": problem}
    kappa = gate_fires(gate, tau)
    raw_norm = math.sqrt(float(np.dot(rows.ravel(), rows.ravel())))
    applied = None
    if kappa:
        applied, capped = safety.cap_residual(rows)
        if capped:
            safety.note("residual_cap", "scale", norm_before=raw_norm, norm_after=float(np.linalg.norm(applied)))
    return applied, {"gate": gate, "kappa": int(kappa), "residual_norm": raw_norm,
                     "residual_max_trans_m": float(np.max(np.linalg.norm(rows[:, :3], axis=1))),
                     "applied_norm": None if applied is None else float(np.linalg.norm(applied)), "call_s": call_s}
