"""Training throughput (samples/s) per stage through the real trainer (collate, forward, backward,
clip, AdamW step), chained ae -> video -> action on a few episodes of the store.

    python benchmarks/bench_train.py --preset small --data data/demos --threads 2
    python benchmarks/bench_train.py --profile --preset small --data data/demos --out /tmp/prof

--together: the three action-stage variants the reproduction trains (FAWAM, obs_only, ge_act), each
alone and then the three in lockstep (fawam.train.trainer.fit_together, one memo of the frozen
video model's hidden states), in one run: seconds per step of each alone, of the three together,
and whether the lockstep runs' weights equal the lone ones' bit for bit.

--profile: where each step's time goes (benchmarks/train_profile.py: data assembly, the frozen
video model, the trained network's forward and backward, the optimiser, the all-reduce) for the
stages ae, video, action and the three VLA variants, in one process of `--threads` threads and in
two gloo processes of one thread (`accelerate launch`), and with `--compile` also in one process
with the trained module under torch.compile (it needs a C++ compiler), in one run; the table is
printed and written to <out>/profile.json.

The first `--warmup` steps are excluded. The numbers size the `small` preset's step counts
(fawam.presets.TRAIN_PRESETS) for the <= 45 min budget of stages 0-2 on 2 cores. The machine's
cores are shared, so run it when nothing else is (the script prints the 1-minute load average).
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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
    ap.add_argument("--profile", action="store_true", help="the per-part profile of every stage and VLA variant")
    ap.add_argument("--compile", action="store_true",
                    help="with --profile: also one process with the trained module under torch.compile")
    ap.add_argument("--together", action="store_true",
                    help="the action variants alone against in lockstep (one memo of the video features)")
    ap.add_argument("--layout", default=None, help=argparse.SUPPRESS)   # set for the launched processes
    args = ap.parse_args()
    if args.profile:
        return profile(args)
    if args.together:
        return together(args)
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


# ---- --together ----------------------------------------------------------------------------------

VARIANTS = {"action": {}, "obs_only": {"predict_wrench": False},
            "ge_act": {"use_force_obs": False, "predict_wrench": False}}   # fawam.reproduce.plan's three


def _step_gaps(run_dir: Path, warmup: int) -> list[float]:
    """Seconds per step after `warmup` from metrics.csv (log_every 1: batch / samples_per_s, the
    time between the run's consecutive rows; in lockstep that is a whole round, every variant's
    step of it, since each run logs once per round)."""
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))[warmup:]
    batch = json.loads((run_dir / "run.json").read_text())["train"]["batch_size"]
    return [batch / float(r["samples_per_s"]) for r in rows]


def _median(xs: list[float]) -> float:
    return sorted(xs)[len(xs) // 2]


def together(args) -> int:
    from safetensors.torch import load_file

    from fawam.train.trainer import run_stages_together

    torch.set_num_threads(args.threads)
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_train_together_"))
    args.out = str(out)
    for stage in ("ae", "video"):
        if not (out / stage / "final").is_dir():
            opts = _opts(args, stage, steps=4)
            run_stage(build_stage(opts), opts.run_dir, progress=False)
    load0 = os.getloadavg()[0]

    def opts_of(name, prefix):
        import dataclasses

        return dataclasses.replace(_opts(args, "action", run_name=f"{prefix}_{name}", steps=args.steps),
                                   **VARIANTS[name])

    alone = {}
    for name in VARIANTS:
        o = opts_of(name, "alone")
        run_stage(build_stage(o), o.run_dir, progress=False)
        alone[name] = _median(_step_gaps(o.run_dir, args.warmup))
    group = [opts_of(name, "together") for name in VARIANTS]
    t0 = time.perf_counter()
    results = run_stages_together([build_stage(o) for o in group], [o.run_dir for o in group], progress=False)
    wall = time.perf_counter() - t0
    round_s = _median(_step_gaps(group[0].run_dir, args.warmup))
    same = {}
    for name, o in zip(VARIANTS, group):
        a = load_file(out / f"alone_{name}" / "final" / "model.safetensors")
        b = load_file(o.run_dir / "final" / "model.safetensors")
        same[name] = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    report = {"preset": args.preset, "threads": args.threads, "steps": args.steps, "warmup": args.warmup,
              "alone_s_per_step": alone, "alone_sum_s": sum(alone.values()),
              "together_s_per_round": round_s, "together_wall_s": round(wall, 1),
              "speedup": sum(alone.values()) / round_s, "identical_weights": same,
              "feature_memo": results[0]["feature_memo"], "load_avg_1min_start": load0,
              "load_avg_1min_end": os.getloadavg()[0]}
    for name, sec in alone.items():
        print(f"alone    {name:9s} {sec:.3f} s/step")
    print(f"alone    sum       {report['alone_sum_s']:.3f} s per step of all three")
    print(f"together           {report['together_s_per_round']:.3f} s per step of all three "
          f"({report['speedup']:.2f}x); weights identical: {same}")
    (out / "together.json").write_text(json.dumps(report, indent=1))
    return 0


# ---- --profile ---------------------------------------------------------------------------------

PROFILED = (("ae", "none"), ("video", "none"), ("action", "none"), ("vla", "none"), ("vla", "forcevla"),
            ("vla", "tavla"))


def _opts(args, stage, force="none", run_name=None, steps=None):
    from fawam.train.stages import RunOptions

    return RunOptions(stage=stage, preset=args.preset, data=args.data, out=args.out, vla_force=force,
                      run_name=run_name, max_episodes_per_task=args.episodes_per_task,
                      overrides={"log_every": 1, "ckpt_every": 10**6, "eval_every": 0,
                                 **({"steps": steps} if steps else {})})


def _profile_layout(args, compile: bool = False) -> dict:
    """This process's share of one layout: every profiled stage on the upstream checkpoints."""
    from train_profile import profile_stage

    out = {}
    for stage, force in PROFILED:
        name = stage if stage != "vla" else f"vla_{force}"
        opts = _opts(args, stage, force, run_name=f"profile_{args.layout}{'_compiled' if compile else ''}_{name}")
        out[name] = profile_stage(name, opts, args.steps, args.warmup + (3 if compile else 0), compile)
    return out


def profile(args) -> int:
    from train_profile import DATA_PARTS, PARTS, write_rank

    if args.out is None:
        args.out = tempfile.mkdtemp(prefix="bench_train_profile_")
    out = Path(args.out)
    if args.layout:                                     # a launched process: measure and write
        torch.set_num_threads(1)
        write_rank(out / f"profile_{args.layout}.json", _profile_layout(args))
        return 0
    from fawam.train.stages import build_stage
    from fawam.train.trainer import run_stage

    for stage in ("ae", "video"):      # what the profiled stages read (a few steps each suffice for timing)
        if not (out / stage / "final").is_dir():
            opts = _opts(args, stage, steps=4)
            run_stage(build_stage(opts), opts.run_dir, progress=False)
    load0 = os.getloadavg()[0]
    torch.set_num_threads(args.threads)
    args.layout = f"1x{args.threads}"
    layouts = {args.layout: _profile_layout(args)}
    if args.compile:
        layouts[f"{args.layout} compiled"] = _profile_layout(args, compile=True)
    here = Path(__file__).resolve()
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2",
           "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
           "--main_process_port", str(29650 + os.getpid() % 1000), str(here), "--profile", "--layout", "2x1",
           "--preset", args.preset, "--data", args.data, "--out", str(out), "--steps", str(args.steps),
           "--warmup", str(args.warmup), "--episodes-per-task", str(args.episodes_per_task)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(here.parent), os.environ.get("PYTHONPATH", "")])}
    subprocess.run(cmd, check=True, env=env)
    layouts["2x1"] = json.loads((out / "profile_2x1.json").read_text())
    report = {"preset": args.preset, "torch": torch.__version__, "steps": args.steps, "warmup": args.warmup,
              "load_avg_1min_start": load0, "load_avg_1min_end": os.getloadavg()[0], "layouts": layouts}
    (out / "profile.json").write_text(json.dumps(report, indent=1))
    print(f"median ms per step (share of the step); preset {args.preset}, {args.steps} steps after {args.warmup}")
    head = ["stage", "layout", "batch", "it/s", "data", *PARTS]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for name in layouts[next(iter(layouts))]:
        for layout, res in layouts.items():
            r = res[name]
            cells = [f"{1000 * r[p]:.0f} ({100 * r[p] / r['total']:.0f}%)" for p in PARTS]
            data = sum(r[p] for p in DATA_PARTS)
            print(f"| {name} | {layout} | {r['batch_size']} | {r['steps_per_s']:.2f} | "
                  f"{1000 * data:.0f} ({100 * data / r['total']:.0f}%) | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
