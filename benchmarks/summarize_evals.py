"""One Markdown table of every `fawam eval` output directory under a folder: per task successes
of the trials with the 95% Wilson interval, the overall rate and the failure reasons.

    python benchmarks/summarize_evals.py runs/scripted_corrector/eval [--json records.json]

`--json` also writes every run's compact records (its command, config id, checkpoint ids, seeds,
provenance, and per episode: task, seed, success, failure reason, duration), the few figures a
table reads, without the episodes' full records.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", type=Path)
    p.add_argument("--json", type=Path, help="write the compact records here")
    args = p.parse_args()
    infos = {d.name: json.loads((d / "eval_info.json").read_text())
             for d in sorted(args.root.iterdir()) if (d / "eval_info.json").is_file()}
    tasks = sorted({t for info in infos.values() for t in info["tasks"]})
    print("| run | " + " | ".join(tasks) + " | overall [95% Wilson] | failures |")
    print("|---|" + "---|" * (len(tasks) + 2))
    for name, info in infos.items():
        cells = []
        for t in tasks:
            r = info["tasks"].get(t)
            cells.append("-" if r is None else f"{r['successes']}/{r['episodes']}")
        o = info["overall"]
        lo, hi = o["wilson_95"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(o["failures"].items())) or "-"
        print(f"| {name} | " + " | ".join(cells) + f" | {o['successes']}/{o['episodes']} [{lo:.0%}, {hi:.0%}] | {fails} |")
    if args.json:
        keep = ("command", "config_id", "checkpoint_ids", "seeds", "provenance", "tasks", "overall")
        out = {name: {**{k: info.get(k) for k in keep},
                      "episodes": [{k: e.get(k) for k in ("task", "seed", "success", "failure_reason", "duration_s")}
                                   for e in info["episodes"]]}
               for name, info in infos.items()}
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
