"""Chunk splices: where one open-loop chunk hands over to the next.

A new chunk is planned from the newest observation and need not start where the previous one
left the command: measured on the `small` FAWAM at 2000 N/m, the commanded height jumped by up
to 26 mm from one chunk's last action to the next one's first. `blend_splice` (a reported
runtime variant, off by default: RuntimeConfig.splice_blend_steps) shifts the first n actions of
the new chunk by the offset between the command in force and the new chunk's first action,
fading linearly to the chunk's own actions at step start + n. The chunk's end, and so where the
policy means to go, is unchanged; only the jump at the splice is spread over n / 30 s. It is
the cross-fade form of the splice smoothing that ACT's temporal ensembling and real-time chunking
(inpainting the next chunk's prefix) do with more inference.
"""

from __future__ import annotations

import numpy as np


def blend_splice(actions: np.ndarray, last_command: np.ndarray, start: int, steps: int) -> np.ndarray:
    """[T, 6] actions with rows start .. start + steps - 1 moved toward `last_command` (a copy)."""
    out = np.array(actions, dtype=np.float64, copy=True)
    if steps < 1 or not 0 <= start < len(out):
        return out
    offset = np.asarray(last_command, dtype=np.float64) - out[start]
    j = np.arange(len(out) - start)
    weight = np.clip(1.0 - j / steps, 0.0, 1.0)
    out[start:] += weight[:, None] * offset
    return out
