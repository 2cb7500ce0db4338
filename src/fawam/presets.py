"""The one registry of sizes and budgets: `tiny` (tests, minutes), `compact` (one training seed of
the whole v1 reproduction in one sitting of <= 2.5 h on 2 CPU cores), `small` (the reproduction
on 2 CPU cores as first sized, about 10 h a training seed), `paper` (the paper's scale, GPU). Each part of the system reads its section:
collection, training windows, model sizes, training stages 0-2, the residual corrector's epochs
and the intervention episodes per task.

Every layer reads this module, so it imports no torch and nothing of `fawam.train` (`fawam
--help` stays fast). The model config dataclasses live beside their torch modules, so the model
sizes are built on request (`model_preset`), importing them only then.

The training `paper` values are the paper's Appendix (AdamW (0.9, 0.95), eps 1e-8, wd 1e-5,
constant LR after 1000 warmup steps, clip 1.0, batch 64, bf16, DeepSpeed ZeRO-2, 30k steps, LR
3e-5 video, 1.5e-4 action). The paper fine-tunes a pretrained GE video model; ours starts from
scratch, so the `small` preset uses a larger video LR (3e-4) and far fewer steps, sized to train
stages 0-2 in <= 45 min on 2 CPU cores (benchmarks/bench_train.py measures the throughput
behind it).

Model sizes (DiT's name -> size table; SPEC 5):
  tiny:  tests and smoke runs, milliseconds per step on one CPU thread.
  compact: small's data, windows, tokens and step budgets at two thirds of its depth and width
         (video 128 x 4, decoder 64 x 4): steps 2.7x cheaper (benchmarks/budget_shapes.py),
         chosen by the budget study (benchmarks/budget_study.sh, docs/results/budget_v1).
  small: the CPU reproduction; one chunk (video features once + 10 action flow steps) must take
         <= 100 ms at batch 1 (policy level, incl. image encoding and normalisation: measured
         45.7 ms median at one thread by benchmarks/bench_policy.py), and stages 0-2 must train
         in <= 45 min on the shared 2 cores (benchmarks/train_small.sh: 29.9 min).
  paper: GPU scale (GE-like widths; paper resolution 192 x 256, Appendix).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING

from fawam.data.windows import WindowConfig

if TYPE_CHECKING:   # the model configs live beside their torch modules; imported where built
    from fawam.models import ActionDiTConfig, AutoencoderConfig, VideoDiTConfig, VlaConfig

PRESET_NAMES = ("tiny", "compact", "small", "paper")


def get_preset(table: dict, name: str):
    if name not in table:
        raise ValueError(f"unknown preset {name!r}; valid presets: {list(table)}")
    return table[name]


# ---- collection ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class CollectPreset:
    demos_per_task: int
    image_width: int
    image_height: int
    first_seed: int = 0          # demonstration seeds: first_seed .. first_seed + demos - 1


COLLECT_PRESETS = {
    "tiny": CollectPreset(demos_per_task=3, image_width=128, image_height=96),
    "compact": CollectPreset(demos_per_task=90, image_width=128, image_height=96),
    "small": CollectPreset(demos_per_task=90, image_width=128, image_height=96),
    "paper": CollectPreset(demos_per_task=90, image_width=256, image_height=192),
}

# Seeds: demonstrations from 0, intervention episodes from INTERVENTION_FIRST_SEED, evaluation from
# EVAL_FIRST_SEED, far apart so that no two of them overlap.
INTERVENTION_FIRST_SEED = 500_000
EVAL_FIRST_SEED = 1_000_000

INTERVENTION_EPISODES = {"tiny": 2, "compact": 20, "small": 20, "paper": 20}   # per task (paper: 20)
# ... and, after them, this many per task under the task's mid-episode perturbation (seeds
# continuing from the nominal ones). The paper names richer perturbations in the correction data
# as its remedy for the corrector's limited recovery (Sec. 5); on a base that succeeds nominally
# 90% of the time the nominal episodes hold few corrections to learn from (2-6% of frames).
INTERVENTION_PERTURBED_EPISODES = {"tiny": 1, "compact": 20, "small": 20, "paper": 20}


# ---- training windows (chunk length, memory/future strides) -------------------------------------

WINDOW_PRESETS = {
    "tiny": WindowConfig(chunk_len=8, memory_frames=1, future_frames=1, memory_stride=8, future_stride=8),
    "small": WindowConfig(chunk_len=30, memory_frames=2, future_frames=2, memory_stride=30, future_stride=15,
                          latent_stride=3),
    "paper": WindowConfig(chunk_len=30, memory_frames=4, future_frames=4, memory_stride=30, future_stride=7),
}
WINDOW_PRESETS["compact"] = WINDOW_PRESETS["small"]    # the same windows: only widths, depths and budgets differ
WINDOW_PRESETS["demo"] = WINDOW_PRESETS["small"]          # `fawam demo`: the small model on its own budget


# ---- model sizes --------------------------------------------------------------------------------

@dataclass
class ModelPreset:
    image_hw: tuple
    autoencoder: AutoencoderConfig
    video: VideoDiTConfig
    action: ActionDiTConfig

    def __post_init__(self):
        # The three stages must fit together; fail at construction, not deep inside a forward.
        self.validate()

    def validate(self):
        """Raise ValueError, naming the fields, when the three stages do not fit together."""
        ds = 2 ** len(self.autoencoder.channels)
        h, w = self.image_hw
        if h % ds or w % ds:
            raise ValueError(f"image_hw {self.image_hw} is not divisible by the autoencoder's {ds}x downsampling "
                             f"({len(self.autoencoder.channels)} stages)")
        latent_hw = (h // ds, w // ds)
        if tuple(self.video.latent_hw) != latent_hw:
            raise ValueError(f"video.latent_hw {tuple(self.video.latent_hw)} != {latent_hw}, the autoencoder's "
                             f"latent size for image_hw {self.image_hw}")
        if self.video.latent_channels != self.autoencoder.latent_channels:
            raise ValueError(f"video.latent_channels {self.video.latent_channels} != autoencoder.latent_channels "
                             f"{self.autoencoder.latent_channels}")
        if self.action.depth != self.video.depth:
            raise ValueError(f"action.depth {self.action.depth} != video.depth {self.video.depth}: the decoder "
                             "needs one action block per video block (GE-Act)")
        if self.action.video_dim != self.video.hidden_dim:
            raise ValueError(f"action.video_dim {self.action.video_dim} != video.hidden_dim {self.video.hidden_dim}")
        for name, dim, heads in (("video", self.video.hidden_dim, self.video.num_heads),
                                 ("action", self.action.hidden_dim, self.action.num_heads)):
            if dim % heads:
                raise ValueError(f"{name}.hidden_dim {dim} is not divisible by {name}.num_heads {heads}")
        if self.action.force.window < 1 or self.action.chunk_len < 1:
            raise ValueError("action.force.window and action.chunk_len must be >= 1")

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d):
        from fawam.models import ActionDiTConfig, AutoencoderConfig, ForceEncoderConfig, VideoDiTConfig

        action = dict(d["action"])
        action["force"] = ForceEncoderConfig(**action["force"])
        video = dict(d["video"], latent_hw=tuple(d["video"]["latent_hw"]))
        ae = dict(d["autoencoder"], channels=tuple(d["autoencoder"]["channels"]))
        return cls(image_hw=tuple(d["image_hw"]), autoencoder=AutoencoderConfig(**ae),
                   video=VideoDiTConfig(**video), action=ActionDiTConfig(**action))


def _tiny_model() -> ModelPreset:
    from fawam.models import ActionDiTConfig, AutoencoderConfig, ForceEncoderConfig, VideoDiTConfig

    return ModelPreset(
        image_hw=(96, 128),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(8, 16, 16)),
        video=VideoDiTConfig(memory_frames=1, future_frames=1, latent_hw=(12, 16), patch_size=4,
                             hidden_dim=64, depth=3, num_heads=2, vocab_size=256),
        action=ActionDiTConfig(chunk_len=8, hidden_dim=64, depth=3, num_heads=2, video_dim=64,
                               force=ForceEncoderConfig(hidden_dim=64, out_dim=64)),
    )


def _small_model() -> ModelPreset:
    from fawam.models import ActionDiTConfig, AutoencoderConfig, ForceEncoderConfig, VideoDiTConfig

    return ModelPreset(
        image_hw=(96, 128),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(16, 32, 64)),  # ~30 img/s train, 1 thread
        # Patch 4 (12 tokens per frame, 144 per sample): measured 37 training samples/s at one
        # thread against 8 with patch 2 (576 tokens), on the shared 2-core machine; the world
        # model gets 4.5x the samples within the 45 min budget, and the decoder's cross-attention
        # over 144 tokens is cheaper at inference too.
        video=VideoDiTConfig(memory_frames=2, future_frames=2, latent_hw=(12, 16), patch_size=4,
                             hidden_dim=192, depth=6, num_heads=3),
        # The decoder is narrower than the video model (as GE-Act's is): its 10 flow steps per
        # chunk cost as much as the one video forward at this width (bench_models.py).
        action=ActionDiTConfig(chunk_len=30, hidden_dim=96, depth=6, num_heads=2, video_dim=192,
                               force=ForceEncoderConfig(hidden_dim=256, out_dim=256)),
    )


def _compact_model() -> ModelPreset:
    """small's data, windows, autoencoder and tokens (patch 4, 2 memory + 2 future frames), at two
    thirds of its depth and width: benchmarks/budget_shapes.py measured its steps 2.7x cheaper
    than small's (video, action decoder and VLA alike)."""
    from fawam.models import ActionDiTConfig, AutoencoderConfig, ForceEncoderConfig, VideoDiTConfig

    return ModelPreset(
        image_hw=(96, 128),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(16, 32, 64)),
        video=VideoDiTConfig(memory_frames=2, future_frames=2, latent_hw=(12, 16), patch_size=4,
                             hidden_dim=128, depth=4, num_heads=2),
        action=ActionDiTConfig(chunk_len=30, hidden_dim=64, depth=4, num_heads=2, video_dim=128,
                               force=ForceEncoderConfig(hidden_dim=256, out_dim=256)),
    )


def _paper_model() -> ModelPreset:
    from fawam.models import ActionDiTConfig, AutoencoderConfig, ForceEncoderConfig, VideoDiTConfig

    return ModelPreset(
        image_hw=(192, 256),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(64, 128, 256)),
        video=VideoDiTConfig(memory_frames=4, future_frames=4, latent_hw=(24, 32), patch_size=2,
                             hidden_dim=1024, depth=28, num_heads=16, vocab_size=32768),
        action=ActionDiTConfig(chunk_len=30, hidden_dim=512, depth=28, num_heads=8, video_dim=1024,
                               force=ForceEncoderConfig(hidden_dim=256, out_dim=256)),
    )


MODEL_PRESETS: dict[str, Callable[[], ModelPreset]] = {"tiny": _tiny_model, "compact": _compact_model,
                                                       "small": _small_model, "paper": _paper_model,
                                                       "demo": _small_model}


def model_preset(name: str) -> ModelPreset:
    """A fresh copy of a named model size (edit it freely, e.g. dataclasses.replace for ablations)."""
    return get_preset(MODEL_PRESETS, name)()


# ---- baselines: the pi-style VLA (fawam.models.vla) --------------------------------------------

@dataclass
class VlaPreset:
    """A VLA baseline's model: the stage-0 autoencoder it reads latents from, and the VLA."""

    image_hw: tuple
    autoencoder: AutoencoderConfig
    vla: VlaConfig

    def __post_init__(self):
        ds = 2 ** len(self.autoencoder.channels)
        h, w = self.image_hw
        if h % ds or w % ds or tuple(self.vla.latent_hw) != (h // ds, w // ds):
            raise ValueError(f"vla.latent_hw {tuple(self.vla.latent_hw)} does not fit image_hw {self.image_hw} "
                             f"at the autoencoder's {ds}x downsampling")
        if self.vla.latent_channels != self.autoencoder.latent_channels:
            raise ValueError(f"vla.latent_channels {self.vla.latent_channels} != autoencoder.latent_channels "
                             f"{self.autoencoder.latent_channels}")

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d):
        from fawam.models import AutoencoderConfig, VlaConfig

        ae = dict(d["autoencoder"], channels=tuple(d["autoencoder"]["channels"]))
        vla = dict(d["vla"], latent_hw=tuple(d["vla"]["latent_hw"]))
        return cls(image_hw=tuple(d["image_hw"]), autoencoder=AutoencoderConfig(**ae), vla=VlaConfig(**vla))


# Prefix and expert sizes: the prefix as wide and deep as FAWAM's video DiT, the expert as its
# action decoder, so the baseline has about FAWAM's trainable parameters (README, Baselines).
VLA_SIZES = {
    "tiny": dict(prefix_dim=64, prefix_depth=3, prefix_heads=2, hidden_dim=64, depth=3, num_heads=2,
                 force_hidden_dim=64),
    "compact": dict(prefix_dim=128, prefix_depth=4, prefix_heads=2, hidden_dim=64, depth=4, num_heads=2,
                    force_hidden_dim=256),
    "small": dict(prefix_dim=192, prefix_depth=6, prefix_heads=3, hidden_dim=96, depth=6, num_heads=2,
                  force_hidden_dim=256),
    "paper": dict(prefix_dim=1024, prefix_depth=28, prefix_heads=16, hidden_dim=512, depth=28, num_heads=8,
                  patch_size=2, force_hidden_dim=256),
}


def vla_preset(name: str, force: str, windows: WindowConfig) -> VlaPreset:
    """The VLA of preset `name` for the windows: FAWAM's autoencoder, image size, views, tasks,
    vocabulary, chunk and wrench window, with the VLA_SIZES widths."""
    from fawam.models import VlaConfig

    m = model_preset(name)
    sizes = {"patch_size": m.video.patch_size, **get_preset(VLA_SIZES, name)}
    vla = VlaConfig(force=force, num_views=len(windows.cameras), latent_channels=m.autoencoder.latent_channels,
                    latent_hw=tuple(m.video.latent_hw), num_tasks=len(windows.tasks), vocab_size=m.video.vocab_size,
                    instruction_len=windows.instruction_len, chunk_len=windows.chunk_len,
                    wrench_window=windows.wrench_window, **sizes)
    return VlaPreset(image_hw=m.image_hw, autoencoder=m.autoencoder, vla=vla)


# ---- training stages 0-2 and the VLA baselines -------------------------------------------------

STAGES = ("ae", "video", "action", "vla")
MIXED_PRECISION = ("no", "bf16", "fp16")
SCHEDULES = ("constant", "cosine")


def _h(default, text: str):
    """A config field with its `fawam train --help` text (fawam.cli.add_options reads `help`)."""
    return field(default=default, metadata={"help": text})


@dataclass
class StageConfig:
    steps: int = _h(1000, "optimiser steps")
    batch_size: int = _h(16, "global batch (all processes together)")
    lr: float = _h(3e-4, "peak learning rate (AdamW)")
    warmup_steps: int = _h(100, "linear warmup steps, then the schedule")
    schedule: str = field(default="constant", metadata={
        "help": "after warmup: constant (the paper's) or cosine (decays to 0 at --steps)", "choices": SCHEDULES})
    betas: tuple = _h((0.9, 0.95), "AdamW betas")
    eps: float = _h(1e-8, "AdamW eps")
    weight_decay: float = _h(1e-5, "AdamW weight decay (matrices only)")
    grad_clip: float = _h(1.0, "gradient norm clip (0: none)")
    mixed_precision: str = field(default="no", metadata={
        "help": "bf16 for the paper preset on GPUs", "choices": MIXED_PRECISION})
    log_every: int = _h(10, "a metrics.csv row every n steps")
    ckpt_every: int = _h(200, "a resumable checkpoint every n steps (and at the end)")
    keep_checkpoints: int = _h(2, "step checkpoints kept (older ones are deleted)")
    eval_every: int = _h(0, "held-out loss every n steps (0: only at the end)")
    eval_samples: int = _h(64, "held-out windows for that loss (fixed, seeded)")
    anchor_stride: int = _h(1, "stages 1-2 and the VLAs: every n-th frame starts a window")
    ae_frame_stride: int = _h(4, "stage 0: every n-th frame of every view goes in the image pool")
    seed: int = _h(0, "model init, batches and noise (a different seed is a retrain)")

    def validate(self) -> None:
        for name in ("steps", "batch_size", "log_every", "ckpt_every", "keep_checkpoints", "eval_samples",
                     "anchor_stride", "ae_frame_stride"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"StageConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.warmup_steps < 0 or self.grad_clip < 0 or self.eval_every < 0:
            raise ValueError("lr must be > 0 and warmup_steps, grad_clip, eval_every >= 0")
        if self.eval_every and self.eval_every % self.log_every:
            raise ValueError(f"eval_every {self.eval_every} must be a multiple of log_every {self.log_every} "
                             "(the held-out loss is written on a metrics row)")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"StageConfig.schedule {self.schedule!r} not in {SCHEDULES}")
        if self.mixed_precision not in MIXED_PRECISION:
            raise ValueError(f"mixed_precision {self.mixed_precision!r} not in {MIXED_PRECISION}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "StageConfig":
        known = {f.name for f in fields(cls)}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown StageConfig fields {sorted(extra)}")
        d = dict(d)
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return cls(**d)


@dataclass
class ResidualTrainConfig:
    """Stage 3's recipe (Appendix), in epochs; the trainer's StageConfig is derived from it."""

    epochs: int = _h(500, "stage 3: training epochs")
    per_class: int = _h(64, "stage 3: intervention and as many non-intervention samples per batch")
    lr: float = 3e-4
    betas: tuple = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 1e-6
    lambda_gate: float = _h(1.0, "stage 3: weight of the gate's loss")
    seed: int = 0
    ckpt_every_epochs: int = _h(25, "stage 3: a resumable checkpoint every n epochs")
    eval_every_epochs: int = _h(5, "stage 3: held-out metrics every n epochs")
    heldout_every: int = _h(10, "stage 3: episodes with seed %% n == n - 1 are held out")
    max_steps_per_epoch: int = _h(0, "stage 3: cap on steps per epoch (0: the training set / batch; smoke runs)")

    def validate(self) -> None:
        for name in ("epochs", "per_class", "ckpt_every_epochs", "eval_every_epochs", "heldout_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ResidualTrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0 or self.lambda_gate < 0 or self.max_steps_per_epoch < 0:
            raise ValueError("lr must be > 0 and weight_decay, lambda_gate, max_steps_per_epoch >= 0")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"] = list(self.betas)
        return d

    def stage_config(self, steps_per_epoch: int) -> StageConfig:
        """The trainer's configuration: epochs become steps, one metrics row (and the epoch means of
        the losses) per epoch, constant LR, no gradient clipping (the corrector's recipe has none)."""
        spe = int(steps_per_epoch)
        cfg = StageConfig(steps=self.epochs * spe, batch_size=2 * self.per_class, lr=self.lr, warmup_steps=0,
                          betas=tuple(self.betas), eps=self.eps, weight_decay=self.weight_decay, grad_clip=0.0,
                          log_every=spe, ckpt_every=self.ckpt_every_epochs * spe, keep_checkpoints=2,
                          eval_every=self.eval_every_epochs * spe, seed=self.seed)
        cfg.validate()
        return cfg


# Fields that may change when a run is resumed: they do not change what a step computes (`steps`
# only under the constant schedule: a cosine's decay is laid over them).
RESUMABLE_CHANGES = ("steps", "log_every", "ckpt_every", "keep_checkpoints", "eval_every")


@dataclass
class TrainPreset:
    ae: StageConfig = field(default_factory=StageConfig)
    video: StageConfig = field(default_factory=StageConfig)
    action: StageConfig = field(default_factory=StageConfig)
    vla: StageConfig = field(default_factory=StageConfig)   # the VLA baselines: the action stage's budget
    action_steps: int = 10            # Euler steps of the action decoder per chunk (sampling)
    video_steps: int = 10             # Euler steps when the world model's future is decoded (evaluation)

    def stage(self, name: str) -> StageConfig:
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; valid stages: {list(STAGES)}")
        return getattr(self, name)


_PAPER_STAGE = dict(batch_size=64, warmup_steps=1000, betas=(0.9, 0.95), eps=1e-8, weight_decay=1e-5, grad_clip=1.0,
                    mixed_precision="bf16", log_every=50, ckpt_every=1000, eval_every=2000, steps=30_000)

TRAIN_PRESETS = {
    "tiny": TrainPreset(
        ae=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, betas=(0.9, 0.999), weight_decay=0.0,
                       log_every=1, ckpt_every=10, ae_frame_stride=2),
        video=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, log_every=1, ckpt_every=10),
        action=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, log_every=1, ckpt_every=10),
        vla=StageConfig(steps=30, batch_size=8, lr=1e-3, warmup_steps=5, log_every=1, ckpt_every=10),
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
        # Action (and, the same budget, VLA) steps: held-out closed-loop success without the corrector
        # was 31% at 1500, 42-44% at 3000, 76% at 6000 and 90% at 9000 (README "Trained FAWAM in
        # closed loop"); the held-out loss was still falling (0.306, 0.248, 0.199).
        action=StageConfig(steps=9000, batch_size=32, lr=3e-4, warmup_steps=100, log_every=10, ckpt_every=250,
                           eval_every=250),
        vla=StageConfig(steps=9000, batch_size=32, lr=3e-4, warmup_steps=100, log_every=10, ckpt_every=250,
                        eval_every=250),
        action_steps=10, video_steps=10),
    "paper": TrainPreset(
        ae=StageConfig(steps=30_000, batch_size=64, lr=1e-3, warmup_steps=1000, betas=(0.9, 0.999), weight_decay=0.0,
                       mixed_precision="bf16", log_every=50, ckpt_every=1000),
        video=StageConfig(lr=3e-5, **_PAPER_STAGE),
        action=StageConfig(lr=1.5e-4, **_PAPER_STAGE),
        vla=StageConfig(lr=1.5e-4, **_PAPER_STAGE),
        action_steps=10, video_steps=10),
}

# `compact`: small's stages, steps and batches on the narrower model (docs/results/budget_v1: at 3000 /
# 6000 / 9000 steps FAWAM w/o Res 26 / 40 / 48 of 80 held-out v1 episodes, pi0.5-style 32 / 60 / 53;
# small's seed 0 at 9000: 61 and 59). Fewer steps cost more points than the narrower model does.
TRAIN_PRESETS["compact"] = dataclasses.replace(TRAIN_PRESETS["small"])

# `fawam demo`: the small model trained on one task's 40 demonstrations inside the demo, a quarter
# to a fifteenth of small's steps (150 / 300 / 600), no held-out loss before the end. Measured on
# 2 cores, suite v1: 3 of 3 held-out Erase boards, the whole demo about 13 minutes with its install.
_DEMO_STEPS = {"ae": (150, 15), "video": (300, 30), "action": (600, 50), "vla": (600, 50)}
TRAIN_PRESETS["demo"] = dataclasses.replace(TRAIN_PRESETS["small"], **{
    st: dataclasses.replace(TRAIN_PRESETS["small"].stage(st), steps=n, warmup_steps=w, log_every=10, ckpt_every=100,
                            eval_every=0)
    for st, (n, w) in _DEMO_STEPS.items()})


# ---- stage 3: the residual corrector --------------------------------------------------------------

# compact: the 20 epochs of docs/results/corrector_scripted, where they were as good as 100 in closed
# loop (66 and 65 of 80 on the scripted base; 31 s against 186 s).
RESIDUAL_EPOCHS = {"tiny": 3, "compact": 20, "small": 500, "paper": 500}
