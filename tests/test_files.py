"""Results are written safely: JSON-able values, directories that appear whole or not at all."""

import json
from pathlib import Path

import numpy as np
import pytest

from fawam.files import TMP_PREFIX, atomic_dir, to_jsonable, write_text_atomic


def test_numpy_values_become_json_and_non_finite_floats_are_kept_or_nulled():
    value = {"a": np.arange(3), 1: (np.float32(0.5), np.int64(2), np.bool_(True)), "p": Path("x/y"),
             "bad": [float("nan"), np.inf, -np.inf]}
    logged = to_jsonable(value)
    assert logged == {"a": [0, 1, 2], "1": [0.5, 2, True], "p": "x/y", "bad": ["nan", "inf", "-inf"]}
    assert to_jsonable(value, nonfinite_as_null=True)["bad"] == [None, None, None]
    json.dumps(to_jsonable(value, nonfinite_as_null=True), allow_nan=False)   # strict JSON
    assert to_jsonable(object).startswith("<class")   # anything else is named, never a crash


def test_a_directory_appears_only_when_complete(tmp_path):
    target = tmp_path / "run" / "final"
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as tmp:
            (tmp / "half.bin").write_bytes(b"1")
            assert not target.exists()
            raise RuntimeError("killed while writing")
    assert not target.exists() and list((tmp_path / "run").iterdir()) == []
    with atomic_dir(target) as tmp:
        (tmp / "v").write_text("1")
    assert (target / "v").read_text() == "1"


def test_an_existing_directory_is_swapped_whole_or_kept(tmp_path):
    target = tmp_path / "ckpt"
    for v in ("1", "2"):
        with atomic_dir(target) as tmp:
            (tmp / "v").write_text(v)
    assert (target / "v").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]
    with pytest.raises(FileExistsError):
        with atomic_dir(target, tag="host-1-", replace=False) as tmp:
            assert tmp.name.startswith(f"{TMP_PREFIX}ckpt-host-1-")
            (tmp / "v").write_text("3")
    assert (target / "v").read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_a_text_file_is_replaced_in_one_step(tmp_path):
    path = tmp_path / "latest"
    write_text_atomic(path, "step_000010")
    write_text_atomic(path, "step_000020")
    assert path.read_text() == "step_000020" and [p.name for p in tmp_path.iterdir()] == ["latest"]
