"""Contact matters, measured: scripted policies with and without force feedback, suite v0 beside v1.

Two settings, on held-out seeds (first seed 3,100,000: apart from training, interventions and the
1,000,000.. evaluation seeds), every task:

  demo   the scripted experts at 30 Hz, as they demonstrate (fawam.sim.experts)
  chunk  the same experts as 1 Hz open-loop chunk policies through the runtime and its safety
         layer (`fawam eval --policy scripted:<mode>`), plus `anchored`: true geometry, no force
         reading, its press re-anchored on the measured wrist pose once per chunk (the best a
         vision + proprio delta policy can represent; fawam.policies.scripted)

Modes: privileged (true geometry + force feedback), blind (true geometry, open-loop press depth),
noisy (camera-grade geometry, no force), noisy_force (that geometry + force feedback), anchored.
Targets on v1 (issue 19): chunk `anchored` <= 50 % averaged over the tasks; `privileged` and
`noisy_force` >= 90 % per task as demonstrators. Chunk episodes are written under OUT/chunk and
resume; the table and every episode outcome go to OUT/contact_gap.json.

    python benchmarks/bench_contact_gap.py --episodes 20 --out outputs/contact_gap
    python benchmarks/bench_contact_gap.py --merge A/contact_gap.json B/contact_gap.json --out outputs/gap

--merge joins the rows of runs made apart (one suite or setting each, in parallel) into one table,
v0 before v1, demo before chunk; each run's commit and seeds are kept beside it.
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from pathlib import Path

from fawam.data.store import provenance
from fawam.eval.config import EvalCommand
from fawam.eval.run import run_eval
from fawam.eval.stats import wilson_interval
from fawam.sim.rollout import expert_success_rate
from fawam.suite import SUITE_VERSIONS, TASK_NAMES

DEMO_MODES = ("privileged", "noisy_force", "blind", "noisy")
CHUNK_MODES = ("privileged", "noisy_force", "blind", "noisy", "anchored")
FIRST_SEED = 3_100_000


def cell(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k:2d}/{n} [{lo:.0%}, {hi:.0%}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suites", nargs="+", default=list(SUITE_VERSIONS), choices=SUITE_VERSIONS)
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--demo-modes", nargs="*", default=list(DEMO_MODES), choices=DEMO_MODES)
    p.add_argument("--chunk-modes", nargs="*", default=list(CHUNK_MODES), choices=CHUNK_MODES)
    p.add_argument("--episodes", type=int, default=20, help="per task, mode and suite")
    p.add_argument("--first-seed", type=int, default=FIRST_SEED)
    p.add_argument("--workers", type=int, default=2, help="worker processes of the chunk evaluations")
    p.add_argument("--out", default="outputs/contact_gap")
    p.add_argument("--merge", nargs="+", metavar="JSON", help="join these runs' contact_gap.json into one table")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.merge:
        return merge([Path(m) for m in args.merge], out)
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    rows: dict[str, dict] = {}
    for suite in args.suites:
        for mode in args.demo_modes:
            t0 = time.perf_counter()
            per_task = {t: expert_success_rate(t, mode, seeds, suite_version=suite) for t in args.tasks}
            rows[f"{suite}/demo/{mode}"] = {t: [{k: r[k] for k in ("seed", "success", "failure_reason")} for r in recs]
                                            for t, recs in per_task.items()}
            print(f"{suite} demo  {mode:12s} [{time.perf_counter() - t0:.0f} s]", flush=True)
        for mode in args.chunk_modes:
            t0 = time.perf_counter()
            info = run_eval(EvalCommand(policy=f"scripted:{mode}", tasks=tuple(args.tasks), trials=args.episodes,
                                        first_seed=args.first_seed, suite_version=suite, workers=args.workers,
                                        out=str(out / "chunk" / suite / mode), progress=False))
            rows[f"{suite}/chunk/{mode}"] = {t: [{"seed": e["seed"], "success": e["success"],
                                                  "failure_reason": e["failure_reason"]}
                                                 for e in info["episodes"] if e["task"] == t] for t in args.tasks}
            print(f"{suite} chunk {mode:12s} [{time.perf_counter() - t0:.0f} s]", flush=True)

    table = gap_table(rows, args.tasks)
    print(table)
    (out / "contact_gap.json").write_text(json.dumps({"seeds": {"first": args.first_seed, "per_task": args.episodes},
                                                      "argv": vars(args), **provenance(), "rows": rows,
                                                      "table": table}, indent=1))


def gap_table(rows: dict, tasks) -> str:
    """Markdown: one row per suite/setting/mode, successes per task with Wilson intervals."""
    header = f"| suite | setting | mode | {' | '.join(tasks)} | mean over tasks | failures |"
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for key, per_task in rows.items():
        suite, setting, mode = key.split("/")
        ks = {t: sum(r["success"] for r in recs) for t, recs in per_task.items()}
        n = sum(len(recs) for recs in per_task.values())
        reasons = collections.Counter(r["failure_reason"] for recs in per_task.values() for r in recs if not r["success"])
        lines.append(f"| {suite} | {setting} | {mode} | " + " | ".join(cell(ks[t], len(per_task[t])) for t in tasks)
                     + f" | {cell(sum(ks.values()), n)} | {dict(reasons)} |")
    return "\n".join(lines)


def merge(paths: list[Path], out: Path) -> None:
    runs = [json.loads(p.read_text()) for p in paths]
    rows = {k: v for run in runs for k, v in run["rows"].items()}
    rows = {k: rows[k] for k in sorted(rows, key=lambda k: (k.split("/")[0], k.split("/")[1] != "demo"))}
    tasks = list(next(iter(rows.values())))
    table = gap_table(rows, tasks)
    print(table)
    sources = [{"file": str(p), **{k: r.get(k) for k in ("seeds", "git_commit", "git_dirty")}} for p, r in zip(paths, runs)]
    (out / "contact_gap.json").write_text(json.dumps({"sources": sources, "rows": rows, "table": table}, indent=1))


if __name__ == "__main__":
    main()
