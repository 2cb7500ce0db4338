"""The one registry of presets: `tiny` (tests, minutes), `small` (the whole reproduction on
2 CPU cores), `paper` (the paper's scale, GPU). Each part of the system reads its section."""

from __future__ import annotations

from dataclasses import dataclass

PRESET_NAMES = ("tiny", "small", "paper")


@dataclass(frozen=True)
class CollectPreset:
    demos_per_task: int
    image_width: int
    image_height: int
    first_seed: int = 0          # demonstration seeds: first_seed .. first_seed + demos - 1


COLLECT_PRESETS = {
    "tiny": CollectPreset(demos_per_task=3, image_width=128, image_height=96),
    "small": CollectPreset(demos_per_task=90, image_width=128, image_height=96),
    "paper": CollectPreset(demos_per_task=90, image_width=256, image_height=192),
}

# Evaluation seeds start far above any training seed so the two never overlap.
EVAL_FIRST_SEED = 1_000_000


def get_preset(table: dict, name: str):
    if name not in table:
        raise ValueError(f"unknown preset {name!r}; valid presets: {list(table)}")
    return table[name]


# ---- training (stages 0-2) ---------------------------------------------------------------------
# Model sizes are fawam.models.presets.MODEL_PRESETS (torch-dependent, so reached through
# `model_preset`); windows (chunk length, memory/future strides) and stage hyper-parameters are here.

from fawam.data.windows import WindowConfig  # noqa: E402
from fawam.train.config import StageConfig, TrainPreset  # noqa: E402

WINDOW_PRESETS = {
    "tiny": WindowConfig(chunk_len=8, memory_frames=1, future_frames=1, memory_stride=8, future_stride=8),
    "small": WindowConfig(chunk_len=30, memory_frames=2, future_frames=2, memory_stride=30, future_stride=15,
                          latent_stride=3),
    "paper": WindowConfig(chunk_len=30, memory_frames=4, future_frames=4, memory_stride=30, future_stride=7),
}

_PAPER_STAGE = dict(batch_size=64, warmup_steps=1000, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-5, grad_clip=1.0,
                    mixed_precision="bf16", log_every=50, ckpt_every=1000, eval_every=2000, steps=30_000)

TRAIN_PRESETS = {
    "tiny": TrainPreset(
        ae=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, betas=(0.9, 0.999), weight_decay=0.0,
                       log_every=1, ckpt_every=10, ae_frame_stride=2),
        video=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, log_every=1, ckpt_every=10),
        action=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, log_every=1, ckpt_every=10),
        action_steps=4, video_steps=4),
    # Sized from benchmarks/bench_train.py on the shared 2-core machine (one process, one thread:
    # autoencoder ~29 images/s, video ~34 samples/s, action ~66 samples/s). Measured with
    # benchmarks/train_small.sh (two gloo processes of one thread, 324 training episodes of 4 tasks):
    # ae 347 s (incl. image pool and latent cache), video 771 s, action 674 s = 29.9 min.
    "small": TrainPreset(
        ae=StageConfig(steps=600, batch_size=16, lr=1e-3, warmup_steps=50, betas=(0.9, 0.999), weight_decay=0.0,
                       log_every=10, ckpt_every=200, ae_frame_stride=12),
        video=StageConfig(steps=1800, batch_size=16, lr=3e-4, warmup_steps=100, log_every=10, ckpt_every=300,
                          eval_every=300),
        action=StageConfig(steps=1500, batch_size=32, lr=3e-4, warmup_steps=100, log_every=10, ckpt_every=250,
                           eval_every=250),
        action_steps=10, video_steps=10),
    "paper": TrainPreset(
        ae=StageConfig(steps=30_000, batch_size=64, lr=1e-3, warmup_steps=1000, betas=(0.9, 0.999), weight_decay=0.0,
                       mixed_precision="bf16", log_every=50, ckpt_every=1000),
        video=StageConfig(lr=3e-5, **_PAPER_STAGE),
        action=StageConfig(lr=1.5e-4, **_PAPER_STAGE),
        action_steps=10, video_steps=10),
}


def model_preset(name: str):
    """The model sizes of a preset (fawam.models.presets; imports torch)."""
    from fawam.models.presets import get_preset as _get_model_preset

    return _get_model_preset(name)
