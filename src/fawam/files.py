"""Writing results safely, shared by the data store, checkpoints, training and the runtime's logs.

`to_jsonable` turns numpy values into what `json` writes. `atomic_dir` fills a hidden temporary
sibling of a directory and renames it onto its real name only when complete, so a killed writer
leaves at most a hidden `.tmp-*` directory and a reader never sees half a directory;
`write_text_atomic` does the same for one small file. This module imports nothing of the project.
"""

from __future__ import annotations

import math
import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

TMP_PREFIX = ".tmp-"


def to_jsonable(value: Any, nonfinite_as_null: bool = False) -> Any:
    """numpy scalars/arrays -> Python numbers/lists, paths -> strings, other objects -> repr.

    Non-finite floats become the strings "nan", "inf", "-inf" (an event log keeps what happened),
    or None with `nonfinite_as_null` (meta.json: strict JSON, a missing number is null)."""
    if type(value) in (str, int, bool) or value is None:   # the common cases first: event logs run at 120 Hz
        return value
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, nonfinite_as_null) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, nonfinite_as_null) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), nonfinite_as_null)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isfinite(v):
            return v
        if nonfinite_as_null:
            return None
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(value, (str, Path)):
        return str(value)
    return repr(value)


def temp_sibling(path: str | os.PathLike, tag: str = "") -> Path:
    """A fresh hidden name beside `path`: `.tmp-<name>-<tag><8 hex>`."""
    path = Path(path)
    return path.parent / f"{TMP_PREFIX}{path.name}-{tag}{secrets.token_hex(4)}"


@contextmanager
def atomic_dir(directory: str | os.PathLike, tag: str = "", replace: bool = True) -> Iterator[Path]:
    """Yield an empty temporary directory to fill; on leaving the block without an error it is
    renamed onto `directory`. An existing complete `directory` is swapped out afterwards when
    `replace`, else FileExistsError is raised and the new one discarded. On an error nothing is
    left behind. `tag` goes into the temporary names (the store puts its host and pid there, so
    that it can tell a dead writer's leftovers from a live one's)."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(directory, tag)
    tmp.mkdir()
    try:
        yield tmp
        try:
            os.rename(tmp, directory)   # atomic; fails (ENOTEMPTY/EEXIST) if a complete one is there
        except OSError as e:
            if not directory.exists():
                raise
            if not replace:
                raise FileExistsError(f"{directory} already exists") from e
            old = temp_sibling(directory, tag)
            os.rename(directory, old)
            os.rename(tmp, directory)
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace a small text file in one step (a pointer file, a run's config): readers see the old
    text or the new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
