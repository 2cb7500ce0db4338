"""`fawam train`: the arguments and their handler (wired into fawam.cli; also `python -m fawam.train`).

    fawam train --stage ae     --preset small --data data/demos --out runs/small
    fawam train --stage video  --preset small --data data/demos --out runs/small
    fawam train --stage action --preset small --data data/demos --out runs/small
    fawam train --evaluate     --preset small --data data/demos --out runs/small   # held-out metrics JSON

Stage k reads stage k-1's checkpoint from <out>/<previous stage>/final (or --init) and writes
<out>/<stage or --run-name>/. Ablations of the decoder share stages 0-1:
    fawam train --stage action --preset small --out runs/small --no-force-obs --run-name action_no_obs
Several processes: `accelerate launch --num_processes 2 --cpu -m fawam.train --stage ...`
(DeepSpeed ZeRO-2 + bf16 on GPUs: `accelerate launch --config_file configs/accelerate/paper_zero2.yaml ...`).
A killed run continues where its last checkpoint left off when the same command is run again.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from fawam.presets import PRESET_NAMES
from fawam.presets import STAGES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stage", choices=STAGES, help="ae (stage 0), video (stage 1), action (stage 2)")
    p.add_argument("--preset", choices=PRESET_NAMES, default="small")
    p.add_argument("--data", default="data/demos", help="episode store root")
    p.add_argument("--out", help="run root (default runs/<preset>)")
    p.add_argument("--run-name", help="directory of this stage under --out (default: the stage name)")
    p.add_argument("--init", help="the previous stage's checkpoint (default <out>/<previous stage>/final)")
    p.add_argument("--tasks", nargs="+", help="train on these tasks only (default: every task in the store)")
    p.add_argument("--max-episodes-per-task", type=int, help="cap per task and split (smoke runs)")
    g = p.add_argument_group("stage hyper-parameters (override the preset)")
    for flag, typ in (("steps", int), ("batch-size", int), ("lr", float), ("warmup-steps", int), ("seed", int),
                      ("log-every", int), ("ckpt-every", int), ("eval-every", int), ("anchor-stride", int),
                      ("ae-frame-stride", int), ("mixed-precision", str)):
        g.add_argument(f"--{flag}", type=typ, dest=f"o_{flag.replace('-', '_')}")
    a = p.add_argument_group("action decoder ablations (paper Table 2)")
    a.add_argument("--no-force-obs", action="store_true", help="drop Enc_f and the force offsets (no 'Obs')")
    a.add_argument("--no-wrench-pred", action="store_true", help="predict actions only (no 'Pre')")
    a.add_argument("--action-repr", choices=("delta", "absolute"), help="action representation (default delta)")
    p.add_argument("--resume", choices=("auto", "never"), default="auto",
                   help="auto: continue from the run's last checkpoint if any; never: refuse an existing run")
    p.add_argument("--threads", type=int, help="torch threads (default: cores / processes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--wandb", metavar="PROJECT", help="also log to Weights & Biases (off by default; needs wandb)")
    p.add_argument("--evaluate", action="store_true", help="held-out evaluation of <out>/<run-name or action>/final")
    p.add_argument("--eval-out", help="evaluation JSON path (default <out>/eval_<run-name>.json)")
    p.add_argument("--eval-windows", type=int, default=240, help="held-out windows evaluated")
    p.add_argument("--eval-pngs", type=int, default=4, help="decoded world-model predictions saved as PNG")


def _options(args):
    from fawam.train.stages import RunOptions

    overrides = {k[2:]: v for k, v in vars(args).items() if k.startswith("o_") and v is not None}
    return RunOptions(stage=args.stage or "action", preset=args.preset, data=args.data,
                      out=args.out or os.path.join("runs", args.preset), tasks=tuple(args.tasks) if args.tasks else None,
                      run_name=args.run_name, init=args.init, use_force_obs=not args.no_force_obs,
                      predict_wrench=not args.no_wrench_pred, action_repr=args.action_repr,
                      max_episodes_per_task=args.max_episodes_per_task, overrides=overrides)


def _set_threads(args) -> None:
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // world))


def run_from_args(args) -> int:
    _set_threads(args)
    opts = _options(args)
    if args.evaluate:
        from fawam.train.evaluate import evaluate_run

        report = evaluate_run(opts, out_path=args.eval_out, max_windows=args.eval_windows, pngs=args.eval_pngs)
        print(json.dumps(report["summary"], indent=1))
        return 0
    if args.stage is None:
        raise ValueError("--stage is required (ae, video or action), or --evaluate")
    from tqdm.auto import tqdm

    from fawam.train.stages import build_stage
    from fawam.train.trainer import run_stage

    interval = 0.5 if sys.stderr.isatty() else 30.0
    progress = None if args.no_progress else (lambda it: tqdm(it, desc="episodes", leave=False, mininterval=interval))
    stage = build_stage(opts, progress)
    result = run_stage(stage, opts.run_dir, resume=args.resume == "auto", progress=not args.no_progress,
                       wandb_project=args.wandb)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result, indent=1))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="fawam train", description="train stages 0-2 of the world action model")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_from_args(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"fawam train: error: {e}", file=sys.stderr)
        return 2
