"""A rollout's per-tick trace (`RuntimeConfig.record_trace`; `Rollout.trace`): one row per tick of
what the loop proposed, sent and read, as arrays by key. NaN (or -1 for ids) where a tick had none."""

from __future__ import annotations

import numpy as np

TRACE_KEYS = ("t_s", "base", "executed", "command", "corrected", "hooked", "chunk_id", "step", "sample_t_s",
              "wrench_filtered", "proprio")


class Trace:
    def __init__(self):
        self.rows: dict[str, list] = {k: [] for k in TRACE_KEYS}

    def record(self, t_s: float, base, executed, command, corrected: bool, hooked: bool, chunk_id: int, step: int,
               sample, t0_s: float) -> None:
        """One tick: `corrected` a fired gate's residual row was added, `hooked` the hook's command
        replaced it; `sample` the new sample read after the tick (None if none), its time taken
        from the robot clock's `t0_s` at the rollout's start."""
        nan6 = np.full(6, np.nan)
        tr = self.rows
        tr["t_s"].append(t_s)
        tr["base"].append(nan6 if base is None else base)
        tr["executed"].append(nan6 if executed is None else executed)
        tr["command"].append(nan6 if command is None else command)
        tr["corrected"].append(int(corrected))
        tr["hooked"].append(int(hooked))
        tr["chunk_id"].append(chunk_id)
        tr["step"].append(step)
        tr["sample_t_s"].append(np.nan if sample is None else sample.t_s - t0_s)
        tr["wrench_filtered"].append(nan6 if sample is None else sample.wrench_filtered)
        tr["proprio"].append(np.full(12, np.nan) if sample is None else sample.proprio)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in self.rows.items()}
