"""One trainer for every stage, on `accelerate` (SPEC 5; paper Appendix: AdamW, warmup-constant LR,
grad clip 1.0, bf16 + DeepSpeed ZeRO-2 at the paper's scale; `StageConfig.schedule="cosine"` decays
the LR to zero at the last step instead).

    run_stage(stage, run_dir)   trains stage.train_module for stage.cfg.steps optimiser steps

A stage (fawam.train.stages.Stage, a row of fawam.train.table) brings a config (the trainer adds the
row's policy type and the git commit), a module whose forward returns the loss dict,
its data, and two hooks: the batch sampler (`indices(step)`, `epoch(step)`; default GlobalBatches)
and the held-out metrics (`evaluate(model) -> {val_*: float}`; default the mean loss on a fixed
subset of the held-out data). Stages 0-2 (stages.py) and stage 3 (residual.py) are such stages.

Processes: one CPU process here; `accelerate launch --num_processes N` gives DDP across processes
(gloo on CPU, NCCL on GPUs); `accelerate launch --config_file configs/accelerate/paper_zero2.yaml`
gives DeepSpeed ZeRO-2 with bf16 (needs GPUs and `pip install deepspeed`; not runnable here).
The global batch is fixed by the config; each process computes its slice of it (data.py), so the
loss curve does not depend on the number of processes.

Run directory:

    run.json                    the run's configuration (compared on resume)
    metrics.csv                 step, epoch, losses (the mean over the steps since the previous row),
                                lr, grad_norm, samples_per_s, elapsed_s, the stage's held-out metrics
    checkpoints/step_0000200/   config.json, model.safetensors, normalizer.json,
                                training_state/{optimizer.pt, scheduler.pt, rng.pt, trainer_state.json}
    checkpoints/latest          name of the newest checkpoint written (resume reads the step_* directories)
    final/                      the last step's weights, config and statistics (no training state)

Resuming (the default when checkpoints exist) restores weights, optimiser, scheduler, RNG and
step, truncates metrics.csv to that step, and continues; since every batch and its noise are a
function of (seed, step), the resumed curve is the uninterrupted one. A run directory holding
another configuration is refused (only the stage's `resumable` fields may change: steps and
intervals). run.json and every config.json carry the git commit the run was made from.
Checkpoints are written to a temporary directory and renamed, so a kill never leaves a half
checkpoint behind. SIGTERM (a scheduler's preemption or time limit, `kill`) stops a run after the
step under way with a checkpoint of that step (every run of a lockstep; every process of a DDP
run at the same step) and raises TrainingStopped, so it loses no step; SIGKILL loses the steps
since the last periodic checkpoint. A checkpoint damaged later (a truncated or edited file) is not
resumed from: every part a resume reads is checked first (weights against their recorded ids, the
training state readable, its step the directory's), and the run resumes from the newest intact
checkpoint with a warning naming the damaged ones; with none intact it stops with an error naming
the run.
Under DeepSpeed the optimiser state is sharded; it is saved with accelerate's save_state under
training_state/accelerate/ instead.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from fawam.data.store import provenance
from fawam.files import write_text_atomic
from fawam.policies.checkpoint import (CheckpointDamagedError, CheckpointMismatchError, config_differences,
                                       load_modules, read_config, save_pretrained)
from fawam.train.data import GlobalBatches, sample_seeds
from fawam.train.resume import (STATE_DIR, CheckpointDamagedWarning, StopOnSigterm, checkpoint_dirs,
                                read_resume_state, rng_state, set_rng_state, stop_here, trained_seconds)
from fawam.train.stages import Stage
from fawam.train.table import STAGE_TABLE

GIT_KEYS = ("git_commit", "git_dirty")


# ---- optimiser (nanoGPT's configure_optimizers: decay matrices, not biases / norms / gains) --------

def configure_optimizer(model: torch.nn.Module, cfg) -> torch.optim.Optimizer:
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.dim() >= 2]
    no_decay = [p for p in params if p.dim() < 2]
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps)


def warmup_constant(warmup_steps: int):
    """Linear warmup over `warmup_steps` optimiser steps, then constant (paper: 1000 steps)."""
    def f(step):
        return 1.0 if warmup_steps <= 0 else min(1.0, (step + 1) / warmup_steps)
    return f


def lr_factor(cfg):
    """The LR multiplier per optimiser step: the warmup, then constant or a half cosine from 1 at
    the warmup's end to 0 at `cfg.steps`."""
    warm = warmup_constant(cfg.warmup_steps)
    if cfg.schedule == "constant":
        return warm
    decay_steps = max(1, cfg.steps - cfg.warmup_steps)

    def f(step):
        if step < cfg.warmup_steps:
            return warm(step)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - cfg.warmup_steps) / decay_steps)))
    return f


class Trainer:
    def __init__(self, stage: Stage, run_dir, resume: bool = True, progress: bool = True, accelerator=None,
                 wandb_project: str | None = None):
        from accelerate import Accelerator
        from accelerate.utils import DistributedType

        self.stage, self.cfg = stage, stage.cfg
        p = provenance()
        # run.json and every config.json; the policy type (what loads the checkpoint) is the stage
        # table's, a function of the stage: a run begun before it was recorded resumes
        self.config = {**stage.config, "policy_type": STAGE_TABLE[stage.name].policy_type,
                       **{k: p[k] for k in GIT_KEYS}}
        resumable = [k for k in stage.resumable if not (k == "steps" and stage.cfg.schedule != "constant")]
        self.ignored_on_resume = tuple(f"train.{k}" for k in resumable) + GIT_KEYS + ("policy_type",)
        self.run_dir = Path(run_dir)
        self.progress = progress
        # step_scheduler_with_optimizer=False: one scheduler step per optimiser step, whatever the
        # number of processes (accelerate otherwise steps it once per process).
        self.acc = accelerator or Accelerator(cpu=not torch.cuda.is_available(), step_scheduler_with_optimizer=False,
                                              mixed_precision=self.cfg.mixed_precision,
                                              log_with="wandb" if wandb_project else None)
        self.wandb = bool(wandb_project)
        if self.wandb:                     # optional, off by default; needs `pip install wandb`
            self.acc.init_trackers(wandb_project, config=self.config,
                                   init_kwargs={"wandb": {"name": f"{stage.name}-{Path(run_dir).name}"}})
        acc, cfg = self.acc, self.cfg
        if cfg.batch_size % acc.num_processes:
            raise ValueError(f"global batch {cfg.batch_size} is not divisible by {acc.num_processes} processes")
        self.local_batch = cfg.batch_size // acc.num_processes
        self.deepspeed = acc.distributed_type == DistributedType.DEEPSPEED
        if self.deepspeed:   # no DataLoader is prepared, so DeepSpeed is told the micro-batch directly
            acc.state.deepspeed_plugin.deepspeed_config["train_micro_batch_size_per_gpu"] = self.local_batch
        self.batches = stage.batches or GlobalBatches(len(stage.train_data), cfg.batch_size, cfg.seed)
        self.step = 0
        self.saved_step: int | None = None    # the step of the newest checkpoint this run has on disk
        self.seconds_before = 0.0              # training time of the processes this run resumes (metrics.csv)

        model = stage.train_module
        opt = configure_optimizer(stage.trainable, cfg)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor(cfg))
        self._prepare_run_dir(resume)
        self.damaged_checkpoints: list[str] = []
        self._resume_path, resume_state = self._newest_intact_checkpoint() if resume else (None, None)
        if self._resume_path is not None:
            self._check_resumable(self._resume_path)
            load_modules(self._resume_path, {stage.prefix: stage.trainable})   # before DDP wraps it
        self.model, self.opt, self.sched = acc.prepare(model, opt, sched)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        if self._resume_path is not None:
            self._load_training_state(self._resume_path, resume_state)

    # ---- run directory -------------------------------------------------------------------------

    def _prepare_run_dir(self, resume: bool) -> None:
        run_json = self.run_dir / "run.json"
        if self.acc.is_main_process:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if run_json.is_file():
                if not resume and checkpoint_dirs(self.run_dir):
                    raise ValueError(f"{self.run_dir} already holds a run; resume it, or pick another "
                                     "--out / --run-name")
                diffs = config_differences(json.loads(run_json.read_text()), self.config, self.ignored_on_resume)
                if diffs and checkpoint_dirs(self.run_dir):
                    raise CheckpointMismatchError(
                        f"{self.run_dir} holds a run with another configuration ({'; '.join(diffs[:6])}); "
                        "refusing to resume it. Pick another --out / --run-name.")
            write_text_atomic(run_json, json.dumps(self.config, indent=1))
        self.acc.wait_for_everyone()

    def _newest_intact_checkpoint(self) -> tuple[Path | None, dict | None]:
        """The newest checkpoint every part of which reads back, and its state; (None, None)
        for a run without checkpoints. Skipped damaged ones are named in a warning."""
        for path in checkpoint_dirs(self.run_dir):
            try:
                state = read_resume_state(path, self.deepspeed)
            except CheckpointDamagedError as e:
                self.damaged_checkpoints.append(str(e))
                continue
            if self.damaged_checkpoints and self.acc.is_main_process:
                warnings.warn(f"resuming {self.run_dir} from the older checkpoint {path.name}, skipping damaged "
                              f"ones: {'; '.join(self.damaged_checkpoints)}", CheckpointDamagedWarning, stacklevel=3)
            return path, state
        if self.damaged_checkpoints:
            raise CheckpointDamagedError(
                f"no intact checkpoint to resume the run in {self.run_dir}: {'; '.join(self.damaged_checkpoints)}. "
                f"Move {self.run_dir / 'checkpoints'} aside to train afresh, or pick another --out / --run-name.")
        return None, None

    def _check_resumable(self, path: Path) -> None:
        diffs = config_differences(read_config(path), {**self.config, "format": "fawam-checkpoint", "version": 1},
                                   self.ignored_on_resume + ("modules",))
        if diffs:
            raise CheckpointMismatchError(f"checkpoint {path} is from another configuration "
                                          f"({'; '.join(diffs[:6])}); refusing to resume from it")

    # ---- state -------------------------------------------------------------------------------------

    def _load_training_state(self, path: Path, state: dict) -> None:
        if self.deepspeed:
            self.acc.load_state(str(path / STATE_DIR / "accelerate"))
        else:
            self.opt.load_state_dict(state["optimizer"])
            self.sched.load_state_dict(state["scheduler"])
        set_rng_state(state["rng"])
        self.step = self.saved_step = state["step"]
        if self.step > self.cfg.steps:
            raise ValueError(f"checkpoint {path} is at step {self.step}, beyond the configured {self.cfg.steps} steps")

    def _modules(self) -> dict:
        return {self.stage.prefix: self.acc.unwrap_model(self.model).model, **self.stage.frozen}

    def save_checkpoint(self) -> Path:
        name = f"step_{self.step:07d}"
        ckpt_root = self.run_dir / "checkpoints"
        path = ckpt_root / name
        if self.deepspeed:
            self.acc.save_state(str(self.run_dir / ".ds_state"))   # collective: every process
        if self.acc.is_main_process:
            def write_state(sdir: Path):
                sdir.mkdir()
                if self.deepspeed:
                    shutil.move(str(self.run_dir / ".ds_state"), str(sdir / "accelerate"))
                else:
                    torch.save(self.opt.state_dict(), sdir / "optimizer.pt")
                    torch.save(self.sched.state_dict(), sdir / "scheduler.pt")
                torch.save(rng_state(), sdir / "rng.pt")
                (sdir / "trainer_state.json").write_text(json.dumps(
                    {"step": self.step, "epoch": self.batches.epoch(self.step), "time_utc": time.time()}))

            save_pretrained(path, self.config, self._modules(), self.stage.normalizer,
                            extra_files={STATE_DIR: write_state})
            write_text_atomic(ckpt_root / "latest", name)
            old = sorted(p for p in ckpt_root.glob("step_*") if p.is_dir())[:-self.cfg.keep_checkpoints]
            for p in old:
                shutil.rmtree(p, ignore_errors=True)
        self.acc.wait_for_everyone()
        self.saved_step = self.step
        return path

    def save_final(self) -> Path:
        path = self.run_dir / "final"
        if self.acc.is_main_process:
            save_pretrained(path, {**self.config, "step": self.step}, self._modules(), self.stage.normalizer)
        self.acc.wait_for_everyone()
        return path

    # ---- metrics -----------------------------------------------------------------------------------

    def _columns(self) -> list[str]:
        return (["step", "epoch"] + list(self.stage.loss_keys) +
                ["lr", "grad_norm", "samples_per_s", "elapsed_s"] + list(self.stage.val_keys))

    def _open_metrics(self):
        path = self.run_dir / "metrics.csv"
        rows = []
        if path.is_file():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= self.step]
        self.seconds_before = trained_seconds(rows)
        f = open(path, "w", newline="")
        writer = csv.DictWriter(f, fieldnames=self._columns())
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in self._columns()})
        f.flush()
        return f, writer

    def val_metrics(self) -> dict:
        """The stage's held-out metrics ({} without held-out data)."""
        if self.stage.evaluate is not None:
            return self.stage.evaluate(self.acc.unwrap_model(self.model).model)
        loss = self.validation_loss()
        return {} if loss is None else {"val_loss": loss}

    @torch.no_grad()
    def validation_loss(self) -> float | None:
        """Mean loss on a fixed, seeded subset of held-out windows (fixed noise too)."""
        data = self.stage.val_data
        if data is None or len(data) == 0:
            return None
        n = min(self.cfg.eval_samples, len(data))
        idx = np.random.default_rng([self.cfg.seed, 99]).choice(len(data), n, replace=False)
        seeds = sample_seeds(self.cfg.seed + 1, 0, n)
        module = self.acc.unwrap_model(self.model)
        module.eval()
        total = 0.0
        for i in range(0, n, self.local_batch):
            batch = data.collate(idx[i:i + self.local_batch])
            batch["seeds"] = torch.as_tensor(seeds[i:i + self.local_batch])
            with self.acc.autocast():
                total += float(module(self._to_device(batch))["loss"]) * len(batch["seeds"])
        module.train()
        return total / n

    def _to_device(self, batch):
        return {k: v.to(self.acc.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}

    # ---- the loop ----------------------------------------------------------------------------------

    def fit(self) -> dict:
        """Train to `cfg.steps`; the result dict (final checkpoint, times, held-out metrics)."""
        loop = self.steps()
        with StopOnSigterm() as stop:
            while True:
                try:
                    next(loop)
                except StopIteration as end:
                    return end.value
                if stop.asked(self.acc):
                    stop_here([self])

    def steps(self):
        """The training loop as a generator: one optimiser step (with its logging and checkpoint)
        per `next()`, the result dict as its return value. `fit_together` interleaves several."""
        from tqdm.auto import tqdm

        acc, cfg, stage = self.acc, self.cfg, self.stage
        main = acc.is_main_process
        f, writer = self._open_metrics() if main else (None, None)
        rank_slice = slice(acc.process_index * self.local_batch, (acc.process_index + 1) * self.local_batch)
        # In a log file (not a terminal) the bar is redrawn every 30 s instead of continuously.
        bar = tqdm(total=cfg.steps, initial=self.step, desc=f"stage {stage.name}", disable=not (main and self.progress),
                   dynamic_ncols=True, mininterval=0.5 if sys.stderr.isatty() else 30.0)
        t_start = t_last = time.perf_counter()
        steps_since, loss_sums, val, last = 0, 0.0, {}, {}
        start_step = self.step
        self.model.train()
        try:
            while self.step < cfg.steps:
                idx = self.batches.indices(self.step)
                seeds = sample_seeds(cfg.seed, self.step, cfg.batch_size)
                batch = stage.train_data.collate(idx[rank_slice])
                batch["seeds"] = torch.as_tensor(seeds[rank_slice])
                with acc.autocast():
                    losses = self.model(self._to_device(batch))
                acc.backward(losses["loss"])
                loss_sums = loss_sums + torch.stack([losses[k].detach().float() for k in stage.loss_keys])
                grad_norm = acc.clip_grad_norm_(self.params, cfg.grad_clip) if cfg.grad_clip > 0 else None
                self.opt.step()
                self.sched.step()
                self.opt.zero_grad(set_to_none=True)
                self.step += 1
                steps_since += 1

                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    vals = acc.reduce(loss_sums / steps_since, "mean")
                    loss_sums = 0.0
                    now = time.perf_counter()
                    row = {"step": self.step, "epoch": f"{self.batches.epoch(self.step):.4f}",
                           **{k: f"{float(v):.8g}" for k, v in zip(stage.loss_keys, vals)},
                           "lr": f"{self.sched.get_last_lr()[0]:.6g}",
                           "grad_norm": "" if grad_norm is None else f"{float(grad_norm):.6g}",
                           "samples_per_s": f"{steps_since * cfg.batch_size / max(now - t_last, 1e-9):.2f}",
                           "elapsed_s": f"{now - t_start:.1f}", **{k: "" for k in stage.val_keys}}
                    t_last, steps_since = now, 0
                    if (cfg.eval_every and self.step % cfg.eval_every == 0) or self.step == cfg.steps:
                        if main:
                            val = self.val_metrics()
                            row.update({k: f"{v:.8g}" for k, v in val.items()})
                        acc.wait_for_everyone()
                    last = {k: float(v) for k, v in row.items() if v != ""}
                    if self.wandb:
                        self.acc.log(last, step=self.step)
                    if main:
                        writer.writerow(row)
                        f.flush()
                        bar.set_postfix(loss=row["loss"], **({"val": row["val_loss"]} if row.get("val_loss") else {}),
                                        refresh=False)
                bar.update(1)
                if self.step % cfg.ckpt_every == 0 or self.step == cfg.steps:
                    self.save_checkpoint()
                yield self.step
        finally:
            bar.close()
            if f is not None:
                f.close()
        if self.wandb:
            acc.end_training()
        final = self.save_final()
        result = {"stage": stage.name, "step": self.step, "num_processes": acc.num_processes,
                  "distributed_type": str(acc.distributed_type), "local_batch": self.local_batch,
                  "resumed_from": start_step if self._resume_path else None,
                  "damaged_checkpoints": self.damaged_checkpoints,
                  "final": str(final), "train_seconds": round(time.perf_counter() - t_start, 1),
                  "train_seconds_before": round(self.seconds_before, 1),
                  "val_loss": None, **val, "last": last, **stage.info}
        if stage.finish is not None:
            result.update(stage.finish(self.acc.unwrap_model(self.model).model, acc.process_index,
                                       acc.num_processes) or {})
            acc.wait_for_everyone()
        return result


def run_stage(stage: Stage, run_dir, resume: bool = True, progress: bool = True,
              wandb_project: str | None = None) -> dict:
    return Trainer(stage, run_dir, resume=resume, progress=progress, wandb_project=wandb_project).fit()


def fit_together(trainers: list[Trainer]) -> list[dict]:
    """Run several trainers in one process, step by step: each round advances the ones at the
    lowest step, so runs resumed from different checkpoints fall into step and then move
    together. Each run is the one its `fit()` would give (its own batches, noise, optimiser,
    checkpoints): what they share is work one of them has already done this round (action-stage
    variants reading one frozen video model share its hidden states, fawam.train.stages.FeatureMemo).
    -> one result dict per trainer, in order."""
    loops = [t.steps() for t in trainers]
    results: list[dict | None] = [None] * len(trainers)
    active = set(range(len(trainers)))
    with StopOnSigterm() as stop:
        while active:
            low = min(trainers[i].step for i in active)
            for i in sorted(active):
                if trainers[i].step != low:
                    continue
                try:
                    next(loops[i])
                except StopIteration as end:
                    results[i] = end.value
                    active.discard(i)
            if active and stop.asked(trainers[0].acc):
                stop_here([trainers[i] for i in sorted(active)])
    return results


def run_stages_together(stages: list[Stage], run_dirs: list, resume: bool = True, progress: bool = True) -> list[dict]:
    """`run_stage` for several stages at once, in lockstep (`fit_together`); the action-stage ones
    share one memo of the frozen video model's hidden states, which serves a variant the features
    another computed from the same inputs and weights."""
    from fawam.train.stages import ActionTrain, FeatureMemo

    memo = FeatureMemo()
    for s in stages:
        if isinstance(s.train_module, ActionTrain):
            s.train_module.features = memo
    t0 = time.perf_counter()
    results = fit_together([Trainer(s, d, resume=resume, progress=progress) for s, d in zip(stages, run_dirs)])
    wall = round(time.perf_counter() - t0, 1)
    return [{**r, "together_s": wall, "feature_memo": memo.counts()} for r in results]
