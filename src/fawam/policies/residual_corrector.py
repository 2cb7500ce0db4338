"""The trained force-guided residual corrector, as the runtime's `Corrector` (paper Sec. 3.3).

`fawam.runtime.loop.ControlLoop` hands a corrector the 120 Hz windows it keeps: the measured
filtered wrench [60, 6], the active chunk's prediction interpolated at each of those samples
[60, 6] (equal to the measurement where no prediction existed), the upcoming base actions and
predicted wrenches [H_p, 6], and proprio. The network was trained on 30 Hz features
(`fawam.models.residual.CorrectorFeed`): the tracking error of step j is the filtered wrench at
the end of step j minus the prediction for step j. The runtime calls the corrector on step
boundaries, so the last sample of every 4th tick is exactly such a step end; this adapter takes
those H_e samples. It satisfies the runtime's protocol structurally (no runtime import).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fawam.models.residual import Corrector

TICKS_PER_STEP = 4  # 120 Hz wrench samples per 30 Hz action step


class LearnedCorrector:
    def __init__(self, corrector: Corrector):
        self.corrector = corrector
        self.config = corrector.config
        self.preview_steps = self.config.preview_steps
        if self.config.error_steps * TICKS_PER_STEP > 60:
            raise ValueError(f"H_e={self.config.error_steps} steps needs more than the 60-sample wrench window")

    @classmethod
    def from_pretrained(cls, directory: str | Path, backend: str = "numpy") -> "LearnedCorrector":
        return cls(Corrector.from_pretrained(directory, backend=backend))

    def reset(self) -> None:
        pass

    def step(self, wrench_window_filtered, wrench_pred_window, base_actions_upcoming, wrench_pred_upcoming,
             proprio) -> tuple[np.ndarray, float]:
        c = self.config
        if c.uses_prediction and (wrench_pred_window is None or wrench_pred_upcoming is None):
            # The full corrector reads the predicted wrench; a chunk without one cannot be corrected.
            return np.zeros((c.residual_steps, 6)), 0.0
        kwargs = {}
        if c.uses_prediction:
            err = np.asarray(wrench_window_filtered, np.float64) - np.asarray(wrench_pred_window, np.float64)
            kwargs = {"pred_wrenches": wrench_pred_upcoming,
                      "wrench_error": err[::-1][::TICKS_PER_STEP][:c.error_steps][::-1]}  # [H_e, 6] step ends
        return self.corrector.step(wrench_window_filtered, proprio, base_actions_upcoming, **kwargs)
