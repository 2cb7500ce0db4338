"""Training configuration: one typed dataclass per stage, grouped per preset (no torch here, so
`fawam --help` and the preset registry stay light). The registry itself is fawam.presets.

The `paper` values are the paper's Appendix (AdamW (0.9, 0.95), eps 1e-8, wd 1e-5, constant LR
after 1000 warmup steps, clip 1.0, batch 64, bf16, DeepSpeed ZeRO-2, 30k steps, LR 3e-5 video,
1.5e-4 action). The paper fine-tunes a pretrained GE video model; ours starts from scratch, so
the `small` preset uses a larger video LR (3e-4) and far fewer steps, sized to train stages 0-2
in <= 45 min on 2 CPU cores (benchmarks/bench_train.py measures the throughput behind it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

STAGES = ("ae", "video", "action")
MIXED_PRECISION = ("no", "bf16", "fp16")


@dataclass
class StageConfig:
    steps: int = 1000
    batch_size: int = 16              # global batch (all processes together)
    lr: float = 3e-4
    warmup_steps: int = 100           # linear warmup, then constant (paper)
    betas: tuple = (0.9, 0.95)
    eps: float = 1e-8
    weight_decay: float = 1e-5
    grad_clip: float = 1.0
    mixed_precision: str = "no"       # "bf16" for the paper preset on GPUs
    log_every: int = 10               # metrics.csv row every n steps
    ckpt_every: int = 200             # resumable checkpoint every n steps (and at the end)
    keep_checkpoints: int = 2         # older step checkpoints are deleted
    eval_every: int = 0               # held-out loss every n steps (0: only at the end)
    eval_samples: int = 64            # held-out windows for that loss (fixed, seeded)
    anchor_stride: int = 1            # stages 1-2: every n-th frame starts a window
    ae_frame_stride: int = 4          # stage 0: every n-th frame of every view goes in the image pool
    seed: int = 0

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


# Fields that may change when a run is resumed: they do not change what a step computes.
RESUMABLE_CHANGES = ("steps", "log_every", "ckpt_every", "keep_checkpoints", "eval_every")


@dataclass
class TrainPreset:
    ae: StageConfig = field(default_factory=StageConfig)
    video: StageConfig = field(default_factory=StageConfig)
    action: StageConfig = field(default_factory=StageConfig)
    action_steps: int = 10            # Euler steps of the action decoder per chunk (sampling)
    video_steps: int = 10             # Euler steps when the world model's future is decoded (evaluation)

    def stage(self, name: str) -> StageConfig:
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; valid stages: {list(STAGES)}")
        return getattr(self, name)
