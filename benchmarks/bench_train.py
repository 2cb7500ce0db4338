"""Training throughput (samples/s) per stage through the real trainer (collate, forward, backward,
clip, AdamW step), chained ae -> video -> action on a few episodes of the store.

    python benchmarks/bench_train.py --preset small --data data/demos --threads 2

The first `--warmup` steps are excluded. The numbers size the `small` preset's step counts
(fawam.presets.TRAIN_PRESETS) for the <= 45 min budget of stages 0-2 on 2 cores. The machine's
cores are shared, so run it when nothing else is (the script prints the 1-minute load average).
"""

import argparse
import csv
import json
import os
import tempfile
import time

import torch

from fawam.train.stages import RunOptions, build_stage
from fawam.train.trainer import run_stage


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="small")
    ap.add_argument("--data", default="data/demos")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--episodes-per-task", type=int, default=3)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--out", help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = args.out or tempfile.mkdtemp(prefix="bench_train_")
    report = {"preset": args.preset, "threads": args.threads, "load_avg_1min_start": os.getloadavg()[0],
              "torch": torch.__version__, "stages": {}}
    for stage in ("ae", "video", "action"):
        opts = RunOptions(stage=stage, preset=args.preset, data=args.data, out=out,
                          max_episodes_per_task=args.episodes_per_task,
                          overrides={"steps": args.steps, "log_every": 1, "ckpt_every": 10**6, "eval_every": 0})
        t0 = time.perf_counter()
        built = build_stage(opts)
        t_build = time.perf_counter() - t0
        result = run_stage(built, opts.run_dir, progress=False)
        with open(opts.run_dir / "metrics.csv") as f:
            rows = list(csv.DictReader(f))[args.warmup:]
        rates = sorted(float(r["samples_per_s"]) for r in rows)
        median = rates[len(rates) // 2]
        report["stages"][stage] = {"batch_size": built.cfg.batch_size, "samples_per_s_median": round(median, 2),
                                   "steps_per_s": round(median / built.cfg.batch_size, 3),
                                   "build_s": round(t_build, 1), "finish_s": result.get("train_seconds")}
        print(f"stage {stage:6s} batch {built.cfg.batch_size:3d}: {median:8.2f} samples/s "
              f"({median / built.cfg.batch_size:.3f} steps/s; build {t_build:.1f} s)", flush=True)
    report["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
