"""Where a training step's time goes, per stage and per VLA variant (bench_train.py --profile).

A step of the real trainer (fawam.train.trainer.Trainer: its model, DDP wrapper, optimiser and
batches) is re-run here with a clock around each part:

    windows       EpisodeTimeline.window_at: cutting each sample's window (actions, wrench, proprio)
    normalise     Normalizer.normalize and the latents' standardisation
    collate       the rest of collate: gathering cached latents (memory-mapped float16), stacking
    noise         per_sample_draws: each sample's seeded flow time and noise
    frozen_fwd    the frozen video model's hidden states (stage action only)
    trained_fwd   the trained network's forward and loss (the rest of the forward)
    backward      the backward pass, without gradient synchronisation (DDP no_sync)
    allreduce     the gradients averaged over processes (one flat all_reduce; 0 in one process).
                  DDP overlaps its bucketed all-reduce with backward, so a real step is at most
                  backward + allreduce
    optimizer     clipping, AdamW, the schedule, zero_grad

Run by bench_train.py: one process with N threads in that process, two gloo processes of one
thread under `accelerate launch` (each writes its medians; rank 0's file is read back).
"""

from __future__ import annotations

import json
import os
import time
from collections import defaultdict
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import torch

PARTS = ("windows", "normalise", "collate", "noise", "frozen_fwd", "trained_fwd", "backward", "allreduce",
         "optimizer")
DATA_PARTS = ("windows", "normalise", "collate", "noise")


class Clock:
    """Durations per part of the current step; nested timed calls are charged to the innermost."""

    def __init__(self):
        self.step: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []

    @contextmanager
    def part(self, name: str):
        t0 = time.perf_counter()
        self._stack.append([name, 0.0])
        try:
            yield
        finally:
            _, inner = self._stack.pop()
            dt = time.perf_counter() - t0
            self.step[name] += dt - inner
            if self._stack:
                self._stack[-1][1] += dt

    def wrap(self, fn, name: str):
        def timed(*a, **kw):
            with self.part(name):
                return fn(*a, **kw)
        return timed


@contextmanager
def patched(clock: Clock, stage):
    """Clocks around the functions a step calls (restored afterwards)."""
    import fawam.train.data as data
    import fawam.train.stages as stages
    import fawam.train.vla as vla
    from fawam.data.normalize import Normalizer
    from fawam.data.windows import EpisodeTimeline

    saved = [(EpisodeTimeline, "window_at", EpisodeTimeline.window_at), (Normalizer, "normalize", Normalizer.normalize),
             (data, "normalize_latent_array", data.normalize_latent_array),
             (stages, "per_sample_draws", stages.per_sample_draws), (vla, "per_sample_draws", vla.per_sample_draws)]
    names = {"window_at": "windows", "normalize": "normalise", "normalize_latent_array": "normalise",
             "per_sample_draws": "noise"}
    video = getattr(stage.train_module, "video", None)
    try:
        for owner, attr, fn in saved:
            setattr(owner, attr, clock.wrap(fn, names[attr]))
        if video is not None:
            video.hidden_states = clock.wrap(video.hidden_states, "frozen_fwd")
        yield
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)
        if video is not None:
            del video.hidden_states


def profile_steps(trainer, steps: int, warmup: int) -> dict:
    """Median seconds per part over `steps` instrumented steps after `warmup` (the trainer's own
    model, optimiser and batches; its step counter advances as in training)."""
    from fawam.train.data import sample_seeds

    acc, cfg, stage = trainer.acc, trainer.cfg, trainer.stage
    world = acc.num_processes
    rank_slice = slice(acc.process_index * trainer.local_batch, (acc.process_index + 1) * trainer.local_batch)
    clock, rows = Clock(), []
    trainer.model.train()
    with patched(clock, stage):
        for i in range(warmup + steps):
            clock.step = defaultdict(float)
            t0 = time.perf_counter()
            with clock.part("collate"):
                idx = trainer.batches.indices(trainer.step)
                batch = stage.train_data.collate(idx[rank_slice])
                batch["seeds"] = torch.as_tensor(sample_seeds(cfg.seed, trainer.step, cfg.batch_size)[rank_slice])
            sync = acc.no_sync(trainer.model) if world > 1 else nullcontext()
            with sync:
                with clock.part("trained_fwd"):
                    losses = trainer.model(trainer._to_device(batch))
                with clock.part("backward"):
                    acc.backward(losses["loss"])
            with clock.part("allreduce"):
                if world > 1:
                    grads = [p.grad for p in trainer.params if p.grad is not None]
                    flat = torch._utils._flatten_dense_tensors(grads)
                    torch.distributed.all_reduce(flat)
                    flat /= world
                    for g, s in zip(grads, torch._utils._unflatten_dense_tensors(flat, grads)):
                        g.copy_(s)
            with clock.part("optimizer"):
                if cfg.grad_clip > 0:
                    acc.clip_grad_norm_(trainer.params, cfg.grad_clip)
                trainer.opt.step()
                trainer.sched.step()
                trainer.opt.zero_grad(set_to_none=True)
            trainer.step += 1
            total = time.perf_counter() - t0
            if i >= warmup:
                rows.append({**{p: clock.step.get(p, 0.0) for p in PARTS}, "total": total})
    med = {k: float(np.median([r[k] for r in rows])) for k in (*PARTS, "total")}
    med["steps_per_s"] = 1.0 / med["total"]
    med["batch_size"] = cfg.batch_size
    return med


def profile_stage(name: str, opts, steps: int, warmup: int, compile: bool = False) -> dict:
    """`compile`: the trained module's forward (and so the frozen video model inside stage action's)
    through torch.compile (inductor, CPU), the rest as in training; its first steps compile."""
    from fawam.train.stages import build_stage
    from fawam.train.trainer import Trainer

    built = build_stage(opts)
    trainer = Trainer(built, opts.run_dir, resume=False, progress=False)
    if compile:
        trainer.model = torch.compile(trainer.model)
    out = profile_steps(trainer, steps, warmup)
    out["trained_parameters"] = sum(p.numel() for p in trainer.params)
    out["frozen_parameters"] = sum(p.numel() for m in built.frozen.values() for p in m.parameters())
    return out


def write_rank(path: Path, result: dict) -> None:
    rank = int(os.environ.get("RANK", "0"))
    if rank == 0:
        path.write_text(json.dumps(result, indent=1))
