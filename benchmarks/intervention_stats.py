"""What the operator achieved in an intervention store (`fawam collect --interventions`, or a
reproduction's <out>/data/interventions_<base>): per task, nominal and perturbed, the
operator-assisted successes, the episodes it took over, the share of commands it held, its
trigger kinds and the failures. Read from each episode's meta.json; nothing is run.

    python benchmarks/intervention_stats.py runs/reproduce_compact_v1/data/interventions_action
    python benchmarks/intervention_stats.py DIR --json stats.json
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from fawam.data.store import EpisodeCorruptError, EpisodeStore, read_meta


def store_stats(root: Path) -> dict:
    store, out = EpisodeStore(root), {}
    for task_dir in sorted(p for p in Path(root).iterdir() if p.is_dir()):
        rows = {"nominal": [], "perturbed": []}
        for i in sorted(store.completed_indices(task_dir.name)):
            try:
                m = read_meta(store.path(task_dir.name, i))
            except EpisodeCorruptError:
                continue
            kind = "perturbed" if (m.get("sim_config") or {}).get("perturbation") else "nominal"
            op = m.get("operator") or {}
            rows[kind].append({"seed": m["seed"], "success": bool(m["success"]), "failure": m.get("failure_reason"),
                               "held": int(m.get("intervention_frames", 0)) / max(1, int(m.get("num_frames", 1))),
                               "took_over": int(op.get("interventions", 0)) > 0,
                               "kinds": [r["kind"] for r in op.get("records", [])],
                               "operator_id": m.get("operator_id")})
        out[task_dir.name] = {k: _summary(v) for k, v in rows.items() if v}
    return out


def _summary(rows: list[dict]) -> dict:
    return {"episodes": len(rows), "successes": sum(r["success"] for r in rows),
            "took_over": sum(r["took_over"] for r in rows),
            "held_share": sum(r["held"] for r in rows) / len(rows),
            "kinds": dict(collections.Counter(k for r in rows for k in r["kinds"])),
            "failures": dict(collections.Counter(r["failure"] for r in rows if not r["success"])),
            "operator_ids": sorted({str(r["operator_id"]) for r in rows}), "seeds": [r["seed"] for r in rows]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", type=Path)
    p.add_argument("--json", type=Path, help="write the statistics here")
    args = p.parse_args()
    stats = store_stats(args.root)
    print(f"{'task':18s} {'split':9s} {'success':>8s} {'took over':>9s} {'held':>5s}  kinds / failures")
    for task, splits in stats.items():
        for split, s in splits.items():
            print(f"{task:18s} {split:9s} {s['successes']:>4d}/{s['episodes']:<3d} {s['took_over']:>9d} "
                  f"{100 * s['held_share']:>4.0f}%  {s['kinds']} / {s['failures']}")
    if args.json:
        args.json.write_text(json.dumps({"root": str(args.root), "tasks": stats}, indent=1) + "\n")


if __name__ == "__main__":
    main()
