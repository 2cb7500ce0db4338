"""Model sizes, one registry (DiT's name -> size table; SPEC 5 presets).

tiny:  tests and smoke runs, milliseconds per step on one CPU thread.
small: the CPU reproduction; one chunk (video features once + 10 action flow steps) must take
       <= 100 ms at batch 1 (policy level, incl. image encoding and normalisation: measured
       45.7 ms median at one thread by benchmarks/bench_policy.py), and stages 0-2 must train in
       <= 45 min on the shared 2 cores (benchmarks/train_small.sh: 29.9 min).
paper: GPU scale (GE-like widths; paper resolution 192 x 256, Appendix).
"""

import copy
import dataclasses
from dataclasses import dataclass

from .action_dit import ActionDiTConfig
from .autoencoder import AutoencoderConfig
from .force import ForceEncoderConfig
from .video_dit import VideoDiTConfig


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
        action = dict(d["action"])
        action["force"] = ForceEncoderConfig(**action["force"])
        video = dict(d["video"], latent_hw=tuple(d["video"]["latent_hw"]))
        ae = dict(d["autoencoder"], channels=tuple(d["autoencoder"]["channels"]))
        return cls(image_hw=tuple(d["image_hw"]), autoencoder=AutoencoderConfig(**ae),
                   video=VideoDiTConfig(**video), action=ActionDiTConfig(**action))


def _tiny():
    return ModelPreset(
        image_hw=(96, 128),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(8, 16, 16)),
        video=VideoDiTConfig(memory_frames=1, future_frames=1, latent_hw=(12, 16), patch_size=4,
                             hidden_dim=64, depth=3, num_heads=2, vocab_size=256),
        action=ActionDiTConfig(chunk_len=8, hidden_dim=64, depth=3, num_heads=2, video_dim=64,
                               force=ForceEncoderConfig(hidden_dim=64, out_dim=64)),
    )


def _small():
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


def _paper():
    return ModelPreset(
        image_hw=(192, 256),
        autoencoder=AutoencoderConfig(latent_channels=8, channels=(64, 128, 256)),
        video=VideoDiTConfig(memory_frames=4, future_frames=4, latent_hw=(24, 32), patch_size=2,
                             hidden_dim=1024, depth=28, num_heads=16, vocab_size=32768),
        action=ActionDiTConfig(chunk_len=30, hidden_dim=512, depth=28, num_heads=8, video_dim=1024,
                               force=ForceEncoderConfig(hidden_dim=256, out_dim=256)),
    )


MODEL_PRESETS = {"tiny": _tiny(), "small": _small(), "paper": _paper()}


def get_preset(name) -> ModelPreset:
    """A private copy of a named preset (edit it freely, e.g. dataclasses.replace for ablations)."""
    if name not in MODEL_PRESETS:
        raise ValueError(f"unknown model preset {name!r}; valid presets: {list(MODEL_PRESETS)}")
    return copy.deepcopy(MODEL_PRESETS[name])
