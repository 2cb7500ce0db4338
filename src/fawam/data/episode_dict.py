"""The episode dict that `write_episode` takes, and the checks it must pass before anything is written:

    {"meta": {"task", "episode_index", ...}, "rates_hz": {group: Hz}, "streams": {group: {name: array}}}

Group, stream and task names become directory and file names, so they are kept to a safe alphabet
(no path separators, no leading dot).
"""

from __future__ import annotations

import re

import numpy as np

NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.]*$")


def validate_episode(episode: dict) -> None:
    """Raise ValueError for an episode dict the store cannot write faithfully."""
    meta, streams, rates = episode.get("meta"), episode.get("streams"), episode.get("rates_hz")
    if not isinstance(meta, dict) or not isinstance(streams, dict) or not isinstance(rates, dict):
        raise ValueError("an episode dict needs 'meta' (dict), 'streams' ({group: {name: array}}) and "
                         "'rates_hz' ({group: Hz})")
    for key in ("task", "episode_index"):
        if key not in meta:
            raise ValueError(f"episode meta needs {key!r}")
    if not NAME_RE.match(str(meta["task"])):
        raise ValueError(f"task name {meta['task']!r} must match {NAME_RE.pattern}")
    if int(meta["episode_index"]) < 0:
        raise ValueError(f"episode_index must be >= 0, got {meta['episode_index']}")
    if set(rates) != set(streams):
        raise ValueError(f"rates_hz groups {sorted(rates)} differ from stream groups {sorted(streams)}")
    for group, arrays in streams.items():
        if not NAME_RE.match(group):
            raise ValueError(f"group name {group!r} must match {NAME_RE.pattern}")
        if not (np.isfinite(rates[group]) and rates[group] > 0):
            raise ValueError(f"group {group!r}: rate {rates[group]} must be a positive number")
        if "t_s" not in arrays:
            raise ValueError(f"group {group!r} has no 't_s' stream; every rate keeps its own timestamps")
        t = np.asarray(arrays["t_s"])
        if t.ndim != 1:
            raise ValueError(f"group {group!r}: t_s must be 1-D, got shape {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError(f"group {group!r}: t_s must be strictly increasing")
        for name, arr in arrays.items():
            if not NAME_RE.match(name):
                raise ValueError(f"stream name {group}/{name!r} must match {NAME_RE.pattern}")
            arr = np.asarray(arr)
            if arr.dtype == object or arr.dtype.kind in "USV":
                raise ValueError(f"stream {group}/{name}: dtype {arr.dtype} is not a numeric array")
            if arr.ndim == 0 or len(arr) != len(t):
                raise ValueError(f"stream {group}/{name}: length {arr.shape[:1]} differs from t_s ({len(t)})")
