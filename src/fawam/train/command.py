"""`fawam train`: what one invocation asks for, and running it (the CLI's options are these fields).

    fawam train --stage ae       --preset small --data data/demos --out runs/small
    fawam train --stage video    --preset small --data data/demos --out runs/small
    fawam train --stage action   --preset small --data data/demos --out runs/small
    fawam train --stage vla --vla-force forcevla --preset small --out runs/small   # a baseline
    fawam train --stage residual --preset small --out runs/small             # the corrector (stage 3)
    fawam train --stage residual --variant res_only --out runs/small         # Table 2's "Res" row
    fawam train --evaluate       --preset small --data data/demos --out runs/small   # held-out metrics

The VLA baselines (pi0.5-style `none`, ForceVLA-style `forcevla`, TA-VLA-style `tavla`) read stage
0's checkpoint and write <out>/vla_<force>/. GE-Act, the vision-only FAWAM, is the action stage
with every force part off: --no-force-obs --no-wrench-pred (--run-name ge_act), run without a corrector.
Stage k reads stage k-1's checkpoint from <out>/<previous stage>/final (or --init) and writes
<out>/<stage or --run-name>/. Ablations of the decoder share stages 0-1:
    fawam train --stage action --preset small --out runs/small --no-force-obs --run-name action_no_obs
Stage hyper-parameters (--steps, --lr, ... for stages 0-2; --epochs, --per-class, ... for stage 3)
override the preset's. Several processes: `accelerate launch --num_processes 2 --cpu -m fawam train
--stage ...` (DeepSpeed ZeRO-2 + bf16 on GPUs: `--config_file configs/accelerate/paper_zero2.yaml`).
A killed run continues where its last checkpoint left off when the same command is run again.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

from fawam.train.table import STAGE_TABLE, stage_entry, stage_help


def _help(text: str, **more) -> dict:
    return {"help": text, **more}


@dataclass
class TrainCommand:
    stage: str | None = field(default=None, metadata=_help(stage_help(), choices=tuple(STAGE_TABLE)))
    preset: Literal["tiny", "compact", "small", "paper", "demo"] = "small"
    data: str = field(default="data/demos", metadata=_help("episode store of the demonstrations"))
    out: str | None = field(default=None, metadata=_help("run root (default runs/<preset>)"))
    run_name: str | None = field(default=None, metadata=_help(
        "directory of this stage under --out (default: the stage name; residual_res_only for that variant; "
        "vla_<force> for the VLA)"))
    init: str | None = field(default=None, metadata=_help(
        "the previous stage's checkpoint (default <out>/<previous stage>/final)"))
    tasks: tuple[str, ...] | None = field(default=None, metadata=_help("train on these tasks only (default: all)"))
    max_episodes_per_task: int | None = field(default=None, metadata=_help("cap per task and split (smoke runs)"))
    use_force_obs: bool = field(default=True, metadata=_help(
        "Enc_f and the force offsets ('Obs' of Table 2; --no-force-obs drops them)", flag="force-obs"))
    predict_wrench: bool = field(default=True, metadata=_help(
        "predict the wrench chunk ('Pre'; --no-wrench-pred: actions only)", flag="wrench-pred"))
    force_entry: Literal["adaln", "token", "both"] = field(default="adaln", metadata=_help(
        "where c_t enters the decoder: adaln (the paper's AdaLN offsets), token (one more token, as "
        "TA-VLA's F/T token) or both"))
    action_repr: Literal["delta", "absolute"] | None = field(default=None, metadata=_help(
        "action representation (default: the preset's, delta)"))
    vla_force: Literal["none", "forcevla", "tavla"] = field(default="none", metadata=_help(
        "stage vla: none (pi0.5-style, vision only), forcevla (F/T token fused by a mixture of experts), "
        "tavla (F/T history token + joint wrench prediction)"))
    intervention_data: tuple[str, ...] = field(default=("data/interventions",), metadata=_help(
        "stage 3: intervention episode store(s)"))
    variant: Literal["full", "res_only"] = field(default="full", metadata=_help(
        "stage 3: full (the paper's inputs) or res_only (c_t, base actions, proprio: Table 2's 'Res')"))
    force_encoder: str | None = field(default=None, metadata=_help(
        "stage 3: the stage-2 checkpoint whose frozen encoder gives c_t, 'own' (an encoder trained with "
        "the corrector) or 'fresh' (a random frozen one); default <out>/action/final if it exists, else own"))
    resume: Literal["auto", "never"] = field(default="auto", metadata=_help(
        "auto: continue from the run's last checkpoint if any; never: refuse an existing run"))
    threads: int | None = field(default=None, metadata=_help(
        "torch threads (default: cores / processes; stage 3: 1)"))
    progress: bool = field(default=True, metadata=_help("progress bar"))
    wandb: str | None = field(default=None, metadata=_help(
        "also log to this Weights & Biases project (off by default; needs wandb)"))
    evaluate: bool = field(default=False, metadata=_help(
        "held-out evaluation of <out>/<run-name or action>/final instead of training"))
    eval_out: str | None = field(default=None, metadata=_help("evaluation JSON (default <out>/eval_<run-name>.json)"))
    eval_windows: int = field(default=240, metadata=_help("held-out windows evaluated"))
    eval_pngs: int = field(default=4, metadata=_help("decoded world-model predictions saved as PNG"))

    @property
    def out_dir(self) -> Path:
        return Path(self.out or os.path.join("runs", self.preset))


def _overrides(cls, given: dict) -> dict:
    names = {f.name for f in fields(cls)}
    return {k: v for k, v in given.items() if k in names and v is not None}


def run_options(cmd: TrainCommand, overrides: dict):
    """The stage builders' RunOptions for `cmd` (fawam.train.stages)."""
    from fawam.train.stages import RunOptions

    entry = stage_entry(cmd.stage or "action")
    return RunOptions(stage=entry.name, preset=cmd.preset, data=cmd.data, out=str(cmd.out_dir),
                      tasks=cmd.tasks, run_name=cmd.run_name, init=cmd.init, use_force_obs=cmd.use_force_obs,
                      predict_wrench=cmd.predict_wrench, force_entry=cmd.force_entry, action_repr=cmd.action_repr,
                      vla_force=cmd.vla_force,
                      max_episodes_per_task=cmd.max_episodes_per_task, overrides=_overrides(entry.hyper, overrides),
                      intervention_data=tuple(cmd.intervention_data), variant=cmd.variant,
                      force_encoder=cmd.force_encoder)


def run_together(cmds: list[TrainCommand], overrides: list[dict] | None = None) -> list[dict]:
    """Train several runs in one process in lockstep (fawam.train.trainer.run_stages_together):
    action-stage variants on one video checkpoint compute its hidden states once per step for all
    of them; each run's weights, curve and checkpoints are the ones `run` gives it alone."""
    import time

    import torch

    from fawam.train.trainer import run_stages_together

    if len({(c.stage, c.threads) for c in cmds}) != 1:
        raise ValueError("runs trained together must be of one stage and thread count")
    torch.set_num_threads(cmds[0].threads or stage_entry(cmds[0].stage).threads or max(1, os.cpu_count() or 1))
    t0 = time.perf_counter()
    opts = [run_options(c, o) for c, o in zip(cmds, overrides or [{}] * len(cmds))]
    stages = [stage_entry(c.stage).build(o, None) for c, o in zip(cmds, opts)]
    results = run_stages_together(stages, [o.run_dir for o in opts], resume=all(c.resume == "auto" for c in cmds),
                                  progress=cmds[0].progress)
    wall = round(time.perf_counter() - t0, 2)
    return [{**r, "run_dir": str(o.run_dir), "wall_s": wall} for r, o in zip(results, opts)]


def run(cmd: TrainCommand, overrides: dict) -> dict:
    """Train (or evaluate) what `cmd` asks; `overrides` are hyper-parameters given on the command
    line (None = the preset's), the fields of the stage's config (the stage table's `hyper`:
    StageConfig for stages 0-2 and the VLAs, ResidualTrainConfig for stage 3)."""
    import time

    import torch

    entry = stage_entry(cmd.stage or "action")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    torch.set_num_threads(cmd.threads or entry.threads or max(1, (os.cpu_count() or 1) // world))
    opts = run_options(cmd, overrides)
    if cmd.evaluate:
        from fawam.train.evaluate import evaluate_run

        return evaluate_run(opts, out_path=cmd.eval_out, max_windows=cmd.eval_windows, pngs=cmd.eval_pngs)["summary"]
    if cmd.stage is None:
        raise ValueError(f"--stage is required ({', '.join(STAGE_TABLE)}), or --evaluate")
    from tqdm.auto import tqdm

    from fawam.train.trainer import run_stage

    interval = 0.5 if sys.stderr.isatty() else 30.0
    progress = (lambda it: tqdm(it, desc="episodes", leave=False, mininterval=interval)) if cmd.progress else None
    t0 = time.perf_counter()
    stage = entry.build(opts, progress)
    result = run_stage(stage, opts.run_dir, resume=cmd.resume == "auto", progress=cmd.progress,
                       wandb_project=cmd.wandb)
    return {**result, "run_dir": str(opts.run_dir), "wall_s": round(time.perf_counter() - t0, 2)}


def report(result: dict) -> None:
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result, indent=1))
