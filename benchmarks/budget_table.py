"""The budget study's table and figure (docs/results/budget_v1): held-out closed-loop success of
FAWAM w/o Res and the VLA baselines against the training compute each row rests on.

    python benchmarks/budget_table.py --study runs/budget --out docs/results/budget_v1

Reads what benchmarks/budget_study.sh left under --study: eval_<preset>/<run>_<steps>/eval_info.json
(80 held-out episodes, seeds 1,000,000..) and each run's metrics.csv (elapsed_s at that step), and
`small`'s training seed 0 from docs/results/reproduce_small_v1 (results.json, stages.json: 9000
steps, measured on the machine that ran it). A row's compute is its own training up to that step
plus the stages it rests on (stage 0, and stage 1 for FAWAM), in CPU-hours (wall x 2 cores);
collection and evaluation are left out (the same for every recipe).
"""

import argparse
import csv
import json
from pathlib import Path

ROWS = {"action": "FAWAM w/o Res", "vla_none": "pi0.5-style", "vla_forcevla": "ForceVLA-style"}
SMALL_ROWS = {"action": "fawam_base", "vla_none": "pi05", "vla_forcevla": "forcevla"}
TASKS = ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase")
CORES = 2


def elapsed_at(run_dir: Path, step: int) -> float | None:
    with open(run_dir / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if int(float(r["step"])) == step]
    return float(rows[-1]["elapsed_s"]) if rows else None


def stage_wall(run_dir: Path) -> float:
    """A stage's whole training time from its metrics.csv (its last row), for the shared stages."""
    with open(run_dir / "metrics.csv") as f:
        return float(list(csv.DictReader(f))[-1]["elapsed_s"])


def wilson(k: int, n: int) -> tuple[float, float]:
    from fawam.eval.stats import wilson_interval

    return tuple(wilson_interval(k, n))


def study_rows(study: Path) -> list[dict]:
    out = []
    for ev in sorted(study.glob("eval_*/*/eval_info.json")):
        preset = ev.parent.parent.name.removeprefix("eval_")
        run, _, steps = ev.parent.name.rpartition("_")
        runs = study / f"runs_{preset}"
        info = json.loads(ev.read_text())
        own = elapsed_at(runs / run, int(steps))
        shared = stage_wall(runs / "ae") + (stage_wall(runs / "video") if run == "action" else 0.0)
        batch = json.loads((runs / run / "run.json").read_text())["train"]["batch_size"]
        out.append(_row(preset, run, int(steps), batch, info["overall"], info["tasks"], own, shared,
                        "measured here"))
    return out


def small_rows(small: Path) -> list[dict]:
    res = json.loads((small / "results.json").read_text())["rows"]
    st = json.loads((small / "stages.json").read_text())["stages"]
    out = []
    for run, row in SMALL_ROWS.items():
        r = res[row]
        own = st[run]["wall_s"]                       # a lockstep member: its share of the group's wall
        shared = st["ae"]["wall_s"] + (st["video"]["wall_s"] if run == "action" else 0.0)
        out.append(_row("small", run, 9000, 32, r["overall"], r["per_task"], own, shared,
                        "reproduce_small_v1 seed 0 (another, slower machine)"))
    return out


def _row(preset, run, steps, batch, overall, per_task, own_s, shared_s, where) -> dict:
    k, n = overall["successes"], overall["episodes"]
    return {"preset": preset, "row": ROWS.get(run, run), "run": run, "steps": steps, "batch_size": batch,
            "successes": k, "episodes": n, "wilson_95": wilson(k, n),
            "per_task": {t: per_task[t]["successes"] for t in TASKS if t in per_task},
            "own_train_s": own_s, "shared_train_s": shared_s,
            "cpu_hours": None if own_s is None else round(CORES * (own_s + shared_s) / 3600, 3), "where": where}


def table(rows: list[dict]) -> str:
    head = "| preset | row | steps x batch | success (of 80) [95 %] | E / P / Piv / W | own training (s) | " \
           "with stages 0-1 (CPU-h) | measured |\n|---|---|---|---|---|---|---|---|"
    body = []
    for r in sorted(rows, key=lambda r: (r["row"], r["preset"], r["steps"])):
        lo, hi = r["wilson_95"]
        body.append(f"| {r['preset']} | {r['row']} | {r['steps']} x {r['batch_size']} | {r['successes']} "
                    f"[{100 * lo:.0f}, {100 * hi:.0f}] | " + " / ".join(str(r['per_task'].get(t, '-')) for t in TASKS)
                    + f" | {r['own_train_s']:.0f} | {r['cpu_hours']:.2f} | {r['where']} |")
    return "\n".join([head, *body])


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for (row, preset), marker in zip(sorted({(r["row"], r["preset"]) for r in rows}), "osD^vP*X"):
        pts = sorted((r["cpu_hours"], r) for r in rows if r["row"] == row and r["preset"] == preset)
        xs = [x for x, _ in pts]
        ys = [100 * r["successes"] / r["episodes"] for _, r in pts]
        err = [[y - 100 * r["wilson_95"][0] for y, (_, r) in zip(ys, pts)],
               [100 * r["wilson_95"][1] - y for y, (_, r) in zip(ys, pts)]]
        ax.errorbar(xs, ys, yerr=err, marker=marker, capsize=3, label=f"{row} ({preset})")
    ax.axhline(50, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("training compute of the row (CPU-hours, incl. stages 0-1)")
    ax.set_ylabel("held-out success, suite v1 (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="runs/budget")
    ap.add_argument("--small", default="docs/results/reproduce_small_v1")
    ap.add_argument("--out", default="docs/results/budget_v1")
    args = ap.parse_args()
    rows = study_rows(Path(args.study)) + small_rows(Path(args.small))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "budget.json").write_text(json.dumps(rows, indent=1) + "\n")
    (out / "table.md").write_text(table(rows) + "\n")
    figure(rows, out / "success_vs_compute.png")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
