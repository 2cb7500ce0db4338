"""Train on a store and on its LeRobot round trip: the same held-out losses?

A synthetic store (tests/synthetic_store.py: 2 tasks x seeds 0, 1, 2, 9, 40 frames) is exported with
`fawam export-lerobot` and imported back with `fawam import-lerobot`; stages 0-2 of the tiny preset
are trained a few steps on each copy with `fawam train` (its held-out loss at the last step is
kept), then `fawam train --evaluate` measures the held-out decoder and world-model errors (seed 9 of
each task). Prints both reports side by side and the largest
difference; the round trip is exact, so the runs are too (same seeds, one thread).

    PYTHONPATH=src python benchmarks/bench_lerobot_roundtrip.py [--steps 20] [--out /tmp/lerobot_bench]
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fawam.cli import main  # noqa: E402
from synthetic_store import write_synthetic_store  # noqa: E402


def final_val_loss(stage_dir: Path) -> float:
    """The held-out loss the trainer logged at its last step (metrics.csv's val_loss column)."""
    with open(stage_dir / "metrics.csv") as f:
        return float(list(csv.DictReader(f))[-1]["val_loss"])


def train_and_evaluate(data: Path, run: Path, steps: int) -> dict:
    common = ["--preset", "tiny", "--data", str(data), "--out", str(run), "--no-progress", "--threads", "1"]
    for stage in ("ae", "video", "action"):
        assert main(["train", "--stage", stage, *common, "--steps", str(steps), "--eval-every", "0"]) == 0
    out = run / "eval.json"
    assert main(["train", "--evaluate", *common, "--eval-windows", "48", "--eval-pngs", "0", "--eval-out", str(out)]) == 0
    report = json.loads(out.read_text())
    report["val_loss"] = {stage: final_val_loss(run / stage) for stage in ("ae", "video", "action")}
    return report


def numbers(report: dict) -> dict[str, float]:
    dec, wm = report["decoder"], report["world_model"]
    out = {f"{stage}_val_loss": v for stage, v in report["val_loss"].items()}
    out |= {"action_mse_mean": float(np.mean(dec["action_mse_per_dim"])),
           "wrench_mse_mean": float(np.mean(dec["wrench_mse_per_dim"]))}
    for k, v in wm.items():
        if isinstance(v, dict) and "model_mse" in v:
            out[f"world_model_{k}_mse"] = float(v["model_mse"])
    return out


def run(steps: int, root: Path) -> dict:
    shutil.rmtree(root, ignore_errors=True)
    store, ds, back = root / "store", root / "lerobot", root / "imported"
    write_synthetic_store(store, tasks=("erase_whiteboard", "wipe_vase"), seeds=(0, 1, 2, 9), frames=40)
    t0 = time.perf_counter()
    assert main(["export-lerobot", "--store", str(store), "--out", str(ds)]) == 0
    t1 = time.perf_counter()
    assert main(["import-lerobot", str(ds), "--out", str(back)]) == 0
    t2 = time.perf_counter()
    a = numbers(train_and_evaluate(store, root / "run_store", steps))
    b = numbers(train_and_evaluate(back, root / "run_imported", steps))
    diff = max(abs(a[k] - b[k]) for k in a)
    return {"steps": steps, "export_s": round(t1 - t0, 2), "import_s": round(t2 - t1, 2),
            "original": a, "imported": b, "max_abs_difference": diff}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--out", default="/tmp/lerobot_bench")
    args = p.parse_args()
    print(json.dumps(run(args.steps, Path(args.out)), indent=2))
