"""Checks of what a caller hands a task environment: real numbers, and variations inside the task's
ranges. A string, a bool or a complex number converts to a float without complaint in numpy, and
a NaN or far-off variation builds a scene the task was never meant to be (a NaN board, a box
inside its stop), so both are refused here, before anything touches the simulation.
"""

from __future__ import annotations

import numpy as np

RESET_OPTIONS = ("variation", "out_of_distribution", "hidden")


def real_array(value, what: str) -> np.ndarray:
    """`value` as float64, refused unless it holds only real integers or floats (no bool,
    string, complex or object entries)."""
    a = np.asarray(value)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{what} must hold real numbers (int or float); got dtype {a.dtype} "
                         f"from {type(value).__name__} {value!r}")
    return a.astype(np.float64)


def check_variation(task: str, options: dict, ranges: dict[str, tuple[float, float]],
                    limits: dict[str, tuple[float, float]]) -> dict[str, float]:
    """The variation a reset's `options` ask for, checked: every field known to the task, finite,
    and inside its training range, or, with `out_of_distribution: True`, inside the task's
    physical limits (a field without one has no wider range)."""
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"{task}: unknown reset options {unknown}; valid: {list(RESET_OPTIONS)}")
    given, ood = options.get("variation") or {}, options.get("out_of_distribution", False)
    if not isinstance(given, dict):
        raise ValueError(f"{task}: options['variation'] must be a dict of field -> value; got {type(given).__name__}")
    if not isinstance(ood, bool):
        raise ValueError(f"{task}: options['out_of_distribution'] must be True or False; got {ood!r}")
    out = {}
    for k, v in given.items():
        if k not in ranges:
            raise ValueError(f"{task}: unknown variation {k!r}; valid: {sorted(ranges)}")
        if np.ndim(v) != 0:
            raise ValueError(f"{task}: variation {k!r} must be one number; got {v!r}")
        x = float(real_array(v, f"{task}: variation {k!r}"))
        (lo, hi), (lim_lo, lim_hi) = ranges[k], limits.get(k, ranges[k])
        if ood and not lim_lo <= x <= lim_hi:  # also refuses NaN
            raise ValueError(f"{task}: variation {k}={v!r} outside its physical limits [{lim_lo:.6g}, {lim_hi:.6g}]")
        if not ood and not lo <= x <= hi:
            raise ValueError(f"{task}: variation {k}={v!r} outside its training range [{lo:.6g}, {hi:.6g}]; "
                             f"out_of_distribution=True allows its physical limits [{lim_lo:.6g}, {lim_hi:.6g}]")
        out[k] = x
    return out
