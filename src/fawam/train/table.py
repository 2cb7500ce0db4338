"""The training stages, one table (name -> builder) that `fawam train` (its --stage choices and
help, its run directories, its hyper-parameters), reproduce (the budgets) and the trainer (the
policy type every checkpoint records) read: a new stage is one row here and its builder.

    STAGE_TABLE["action"].build(opts, progress)   # -> fawam.train.stages.Stage for the trainer

Importing this module does not import torch (the CLI's --help stays fast): a builder is named
"module:function" and imported when its stage is built.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from fawam.presets import RESIDUAL_EPOCHS, TRAIN_PRESETS, ResidualTrainConfig, StageConfig, get_preset


def _steps_budget(preset: str, stage: str) -> dict:
    cfg = get_preset(TRAIN_PRESETS, preset).stage(stage)
    return {"steps": cfg.steps, "batch_size": cfg.batch_size, "seed": cfg.seed}


def _epochs_budget(preset: str, stage: str) -> dict:
    return {"epochs": get_preset(RESIDUAL_EPOCHS, preset)}


@dataclass(frozen=True)
class StageEntry:
    name: str
    help: str                            # what `fawam train --help` says of it
    builder: str                         # "module:function", (RunOptions, progress) -> Stage
    policy_type: str                     # config.json's "policy_type" of its checkpoints (fawam.policies.load)
    hyper: type = StageConfig            # the config whose fields its command-line hyper-parameters override
    threads: int | None = None           # its torch threads by default, in one process (never DDP);
                                         # None: cores / processes, under `accelerate launch` too
    budget_of: Callable = _steps_budget  # (preset, stage) -> its steps x batch and seed, or its epochs
    run_name: Callable = lambda opts: opts.stage   # its directory under --out without --run-name

    def build(self, opts, progress=None):
        module, _, name = self.builder.partition(":")
        return getattr(importlib.import_module(module), name)(opts, progress)

    def budget(self, preset: str) -> dict:
        """The steps x batch (and seed) a run of this stage gets under `preset`; epochs for stage 3."""
        return self.budget_of(preset, self.name)


STAGE_TABLE = {e.name: e for e in (
    StageEntry("ae", "stage 0: the image autoencoder", "fawam.train.stages:ae_stage", "fawam"),
    StageEntry("video", "stage 1: the video world model", "fawam.train.stages:video_stage", "fawam"),
    StageEntry("action", "stage 2: the force-envisioned action decoder", "fawam.train.stages:action_stage", "fawam"),
    StageEntry("vla", "the VLA baselines, by --vla-force", "fawam.train.vla:vla_stage", "vla",
               run_name=lambda opts: f"vla_{opts.vla_force}"),
    StageEntry("residual", "stage 3: the force-guided corrector", "fawam.train.residual:residual_run_stage",
               # one thread: batch-128 steps of a 256-wide MLP gain nothing from more (measured here)
               "corrector", hyper=ResidualTrainConfig, threads=1, budget_of=_epochs_budget,
               run_name=lambda opts: "residual" if opts.variant == "full" else f"residual_{opts.variant}"),
)}


def stage_help() -> str:
    return ", ".join(f"{e.name} ({e.help})" for e in STAGE_TABLE.values())


def stage_entry(name: str) -> StageEntry:
    if name not in STAGE_TABLE:
        raise ValueError(f"unknown stage {name!r}; valid stages: {list(STAGE_TABLE)}")
    return STAGE_TABLE[name]
