"""Collecting a preset: wall time and disk (targets for `small`: <= 20 min on 2 cores, <= 3 GB).

    python benchmarks/bench_collect.py --preset small --root data/demos --workers 2

Resumable like `fawam collect`: a rerun on the same root only collects what is missing, and the
figures printed are for the episodes collected in this run plus the whole store on disk.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from fawam.collect.demos import collect_preset
from fawam.sim import TASK_NAMES


def disk_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small")
    p.add_argument("--root", default="data/demos")
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    root = Path(args.root)
    t0 = time.perf_counter()
    summaries = collect_preset(args.preset, args.tasks, root, workers=args.workers, progress=False)
    wall = time.perf_counter() - t0
    for task, s in summaries.items():
        print(f"{task:17s} collected {s['collected']:3d} skipped {s['skipped']:3d} successes {s['successes']:3d} "
              f"failures {s['failures']} wall {s['wall_s']:.0f} s rollout wall/episode {s['sim_s_mean'] or 0:.1f} s", flush=True)
    collected = sum(s["collected"] for s in summaries.values())
    size = disk_bytes(root)
    print(f"total: {collected} episodes collected in {wall / 60:.1f} min with {args.workers} workers "
          f"(target for small: <= 20 min); store on disk {size / 1e9:.2f} GB (target <= 3 GB)")
    print(json.dumps({"preset": args.preset, "wall_s": wall, "disk_bytes": size, "workers": args.workers}))


if __name__ == "__main__":
    main()
