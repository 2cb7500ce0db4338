"""The three stages as configurations of one trainer (SPEC 2, 5; paper, Method: two-stage training).

    ae      stage 0: the conv autoencoder on frames of all views; afterwards every episode's
            latents are cached to <out>/latents/<autoencoder weights id>/ (fawam.data.latents)
    video   stage 1: the latent video DiT, Eq. L_stage1 over the future frames; memory frames
            enter clean at flow time "data" and outside the loss (fawam.models.video_dit)
    action  stage 2: the video DiT frozen (no grad, eval mode, not in the optimiser); the
            force-envisioned decoder trained with L_action + lambda_F L_force on the video
            model's per-block hidden states (future frames at noise, as at inference)
    vla     the baselines (fawam.train.vla): a pi-style VLA on stage 0's latents, no world model

`build_stage(opts)` builds the one `opts.stage` names by the stage table (fawam.train.table, which
stage 3, fawam.train.residual, is a row of too); `latent_windows` is the latent plumbing stages
1-2 and the VLAs share.

A stage gives the trainer: the module to optimise (`train_module`, whose forward returns the
loss dict, so DDP sees a forward), the module saved under its prefix, the frozen modules saved
beside it, the train and held-out windows, and the normaliser; optionally its own batch sampler
and held-out metrics (stage 3, fawam.train.residual, brings both). Each stage's checkpoint holds
every earlier stage's weights, so <out>/action/final is a complete policy directory.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn as nn

from fawam.data.latents import LatentCache
from fawam.data.normalize import Normalizer
from fawam.data.store import read_meta
from fawam.data.windows import EpisodeRef, WindowConfig, select_episodes, suite_version_of
from fawam.models import ActionDiT, ConvAutoencoder, VideoDiT
from fawam.policies.checkpoint import (load_modules, read_config, read_normalizer, require_same_config,
                                       weights_id)
from fawam.policies.fawam_policy import check_compatible
from fawam.presets import RESUMABLE_CHANGES, ModelPreset, StageConfig, TrainPreset
from fawam.train.data import (ImagePool, LatentWindows, latent_stats, per_sample_draws, window_stats)


# ---- what the optimiser sees: forward(batch) -> losses ---------------------------------------------

class AETrain(nn.Module):
    def __init__(self, autoencoder: ConvAutoencoder):
        super().__init__()
        self.model = autoencoder

    def forward(self, batch):
        return {"loss": self.model.loss(batch["images"])}


class VideoTrain(nn.Module):
    def __init__(self, video: VideoDiT):
        super().__init__()
        self.model = video

    def forward(self, batch):
        m = self.model
        future = batch["future"]
        alpha, noise = per_sample_draws(batch["seeds"], ["alpha", tuple(future.shape[1:])], m.config.alpha_dist)
        return {"loss": m.loss(batch["memory"], future, batch["task_id"], batch["instr"],
                               alpha=alpha.to(future.device), noise=noise.to(future.device))}


class FeatureMemo:
    """The frozen video model's hidden states of the last few input sets, keyed by the model's
    weights id and the bytes of every input (memory latents, task, instruction, future noise).
    Action-stage variants trained in lockstep (fawam.train.trainer.fit_together) draw the same
    batch and noise at each step from the same seeds; the first computes the features, the others
    are served the same tensors, so each variant's run is the one it gives alone."""

    def __init__(self, size: int = 4):
        self.size, self.entries, self.hits, self.misses = size, {}, 0, 0

    @staticmethod
    def key(video_id: str, *tensors: torch.Tensor) -> tuple:
        import hashlib

        h = hashlib.blake2b(digest_size=16)
        for t in tensors:
            t = t.detach().cpu().contiguous()
            h.update(f"{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        return video_id, h.hexdigest()

    def get(self, key: tuple, compute: Callable):
        if key in self.entries:
            self.hits += 1
            return self.entries[key]
        self.misses += 1
        value = compute()
        self.entries[key] = value
        while len(self.entries) > self.size:
            self.entries.pop(next(iter(self.entries)))
        return value

    def counts(self) -> dict:
        return {"hits": self.hits, "misses": self.misses}


class ActionTrain(nn.Module):
    """The decoder, with the frozen video model it reads (excluded from grads and the optimiser).
    With `features` (a FeatureMemo shared by variants trained together), the video model's hidden
    states of inputs already seen under the same weights are read back instead of recomputed."""

    def __init__(self, action: ActionDiT, video: VideoDiT, features: FeatureMemo | None = None):
        super().__init__()
        self.model = action
        self.video = video.requires_grad_(False).eval()
        self.features = features
        self._video_id = None              # the frozen weights' id, taken at the first memo lookup

    def train(self, mode: bool = True):
        super().train(mode)
        self.video.eval()                  # frozen: stays in eval mode whatever the trainer asks
        return self

    def forward(self, batch):
        a, memory = self.model, batch["memory"]
        B, V, K, C, h, w = memory.shape
        fshape = (V, self.video.config.future_frames, C, h, w)
        zshape = (a.config.chunk_len, a.config.z_dim)
        v_noise, alpha, z_noise = per_sample_draws(batch["seeds"], [fshape, "alpha", zshape], a.config.alpha_dist)
        dev = memory.device
        v_noise = v_noise.to(dev)

        def compute():
            with torch.no_grad():
                return self.video.hidden_states(memory, batch["task_id"], batch["instr"],
                                                future_noisy=v_noise, alpha=memory.new_zeros(B))
        if self.features is None:
            hidden = compute()
        else:
            if self._video_id is None:
                self._video_id = weights_id(self.video.state_dict())
            inputs = [t for t in (memory, batch["task_id"], batch["instr"], v_noise) if t is not None]
            key = FeatureMemo.key(self._video_id, *inputs)
            hidden = self.features.get(key, compute)
        return a.loss(batch["actions"], hidden, batch["proprio"], batch["wrench_window"], batch["future_wrench"],
                      mask=batch["mask"], alpha=alpha.to(dev), noise=z_noise.to(dev))


# ---- the stage description the trainer consumes ---------------------------------------------------

@dataclass(kw_only=True)
class Stage:
    name: str                         # its row of the stage table (fawam.train.table)
    config: dict                      # config.json of every checkpoint of the run (and run.json)
    train_module: nn.Module
    prefix: str                       # the trained module is saved as <prefix>.*
    frozen: dict                      # prefix -> module saved beside it (earlier stages)
    train_data: object                # len() and collate(indices) -> batch dict
    val_data: object | None
    normalizer: Normalizer | None
    cfg: StageConfig
    loss_keys: tuple = ("loss",)
    finish: Callable | None = None    # called with the trained module after the last step
    info: dict = field(default_factory=dict)
    batches: object | None = None     # indices(step), epoch(step); None: GlobalBatches over train_data
    evaluate: Callable | None = None  # trained module -> {val key: float}; None: mean loss on val_data
    val_keys: tuple = ("val_loss",)   # what `evaluate` returns (metrics.csv columns)
    resumable: tuple = RESUMABLE_CHANGES   # config["train"] fields a resumed run may change

    @property
    def trainable(self) -> nn.Module:
        return self.train_module.model


@dataclass
class RunOptions:
    """What a `fawam train` invocation asks for (CLI flags, or tests)."""

    stage: str
    preset: str
    data: str
    out: str
    tasks: tuple | None = None
    run_name: str | None = None       # directory under `out` (default: the stage name; vla_<force>)
    init: str | None = None           # the previous stage's checkpoint (default: <out>/<prev>/final)
    use_force_obs: bool = True        # ablation "Obs"
    predict_wrench: bool = True       # ablation "Pre"
    force_entry: str = "adaln"        # where c_t enters the decoder (ActionDiTConfig.force_entry)
    action_repr: str | None = None    # override WindowConfig.action_repr
    vla_force: str = "none"           # the VLA baseline's variant (fawam.models.vla.FORCE_VARIANTS)
    max_episodes_per_task: int | None = None
    overrides: dict = field(default_factory=dict)   # StageConfig field -> value (stage 3: ResidualTrainConfig's)
    intervention_data: tuple = ("data/interventions",)   # stage 3: its episode store(s)
    variant: str = "full"             # stage 3: the corrector's input set (ResidualConfig.variant)
    force_encoder: str | None = None  # stage 3: a stage-2 checkpoint, "own" or "fresh" (default: <out>/action/final, else own)

    @property
    def run_dir(self) -> Path:
        """<out>/<run_name>, by default the stage table's name for the stage (fawam.train.table)."""
        from fawam.train.table import stage_entry

        return Path(self.out) / (self.run_name or stage_entry(self.stage).run_name(self))


def resolve(opts: RunOptions):
    """(model preset, windows, train preset, stage config) for the options."""
    from fawam.presets import TRAIN_PRESETS, WINDOW_PRESETS, get_preset, model_preset

    preset = model_preset(opts.preset)
    windows = dataclasses.replace(get_preset(WINDOW_PRESETS, opts.preset))
    if opts.action_repr:
        windows = dataclasses.replace(windows, action_repr=opts.action_repr)
    preset.action = dataclasses.replace(preset.action, use_force_obs=opts.use_force_obs,
                                        predict_wrench=opts.predict_wrench, force_entry=opts.force_entry)
    check_compatible(preset, windows)
    tp: TrainPreset = get_preset(TRAIN_PRESETS, opts.preset)
    cfg = dataclasses.replace(tp.stage(opts.stage), **opts.overrides)
    cfg.validate()
    return preset, windows, tp, cfg


class NoHeldOutWarning(UserWarning):
    """A run whose held-out split is empty: its held-out metrics (val_loss, ...) stay empty."""


def warn_if_nothing_held_out(n_heldout: int, root, heldout_every: int, collect: str = "fawam collect") -> None:
    """Every stage's check on its split: without held-out episodes a run would report
    `val_loss: null` as if that were a result, so it is said once, with the way to get some
    (`collect`: the command that collects this stage's episodes)."""
    if n_heldout == 0:
        warnings.warn(f"nothing is held out of {root}: episodes with seed % {heldout_every} == {heldout_every - 1} "
                      "form the held-out split and there are none, so this run has no held-out metrics "
                      f"(val_loss stays null). Collect at least {heldout_every} consecutive seeds per task, "
                      f"e.g. `{collect} --task <task> --episodes {heldout_every}`.", NoHeldOutWarning, stacklevel=3)


def stage_episodes(opts, windows, image_hw):
    """(train, held-out, skipped): skipped are the damaged episodes left out, (path, reason) each.
    Their images must be the model's `image_hw` (check_image_size)."""
    skipped: list = []
    train = select_episodes(opts.data, "train", windows, opts.tasks, opts.max_episodes_per_task, skipped)
    held = select_episodes(opts.data, "heldout", windows, opts.tasks, opts.max_episodes_per_task, skipped)
    if not train:
        raise ValueError(f"no successful training episodes in {opts.data} (tasks {opts.tasks or 'all'})")
    check_image_size(train + held, windows.cameras, image_hw, opts)
    warn_if_nothing_held_out(len(held), opts.data, windows.heldout_every)
    return train, held, skipped


def _image_hw(meta: dict, camera: str) -> tuple[int, int] | None:
    """(H, W) of an episode's camera images from its meta.json (None if it has none)."""
    shapes = [f["shape"] for f in meta["files"].values() if f["group"] == "frames" and f["name"] == f"image.{camera}"]
    return (int(shapes[0][1]), int(shapes[0][2])) if shapes and len(shapes[0]) == 4 else None


def check_image_size(refs: list[EpisodeRef], cameras, image_hw, opts) -> None:
    """Refuse episodes whose images are not the preset's size, from meta.json (nothing decoded),
    before any stage trains: the autoencoder, convolutional, would train on them and the video
    model fail on their latents (a dataset imported from LeRobot keeps its own size)."""
    H, W = (int(x) for x in image_hw)
    odd = [(r.path, cam, hw) for r in refs for cam in cameras
           if (hw := _image_hw(read_meta(r.path), cam)) not in (None, (H, W))]
    if odd:
        path, cam, (h, w) = odd[0]
        raise ValueError(f"preset {opts.preset!r} reads {H}x{W} (HxW) images, but {len({p for p, _, _ in odd})} of "
                         f"{len(refs)} episodes of {opts.data} hold another size, e.g. {path} camera {cam!r} "
                         f"{h}x{w}; resize the dataset's videos to {W}x{H} (width x height) before importing it, "
                         f"collect at that size (--image-width {W} --image-height {H}), or train a preset of that size")


def skipped_damaged(skipped: list) -> dict[str, str]:
    """The run's record of the damaged episodes its data selection skipped: path -> reason."""
    return {str(p): reason for p, reason in sorted(skipped, key=lambda s: str(s[0]))}


def _data_info(opts, train: list[EpisodeRef], held: list[EpisodeRef], skipped: list) -> dict:
    seeds = lambda refs: {t: sorted(r.seed for r in refs if r.task == t) for t in sorted({r.task for r in refs})}  # noqa: E731
    return {"root": str(opts.data), "tasks": sorted({r.task for r in train}), "train_episodes": len(train),
            "heldout_episodes": len(held), "train_seeds": seeds(train), "heldout_seeds": seeds(held),
            "skipped_damaged": skipped_damaged(skipped), "suite_version": suite_version_of(train + held)}


def _instructions(refs: list[EpisodeRef]) -> dict:
    out = {}
    for r in refs:
        out.setdefault(r.task, r.instruction)
    return out


def base_config(opts, preset, windows, tp, cfg, train, held, skipped) -> dict:
    return {"stage": opts.stage, "preset": opts.preset, "model": preset.to_dict(), "windows": windows.to_dict(),
            "instructions": _instructions(train + held),
            "sampling": {"action_steps": tp.action_steps, "video_steps": tp.video_steps},
            "train": cfg.to_dict(), "data": _data_info(opts, train, held, skipped), "sources": {}}


def encode_episode_fn(autoencoder: ConvAutoencoder, batch: int = 192):
    """images {camera: [T, H, W, 3] uint8} -> latents float16 [T, V, C, h, w] (cameras in dict order)."""
    autoencoder.eval()

    @torch.inference_mode()
    def encode(images: dict) -> np.ndarray:
        x = torch.from_numpy(np.stack(list(images.values()), axis=1))   # [T, V, H, W, 3]
        T, V = x.shape[:2]
        flat = x.reshape(T * V, *x.shape[2:]).permute(0, 3, 1, 2)
        out = torch.cat([autoencoder.encode(flat[i:i + batch]) for i in range(0, len(flat), batch)])
        return out.reshape(T, V, *out.shape[1:]).to(torch.float16).numpy()

    return encode


def latent_cache(opts, windows, autoencoder) -> LatentCache:
    return LatentCache(Path(opts.out) / "latents", weights_id(autoencoder.state_dict()), windows.cameras,
                       windows.latent_stride)


def load_previous(opts, prev: str, preset: ModelPreset, windows: WindowConfig, modules: dict, compare: list):
    """Load the previous stage's checkpoint into `modules`, refusing one of another configuration."""
    path = Path(opts.init) if opts.init else Path(opts.out) / prev / "final"
    if not path.is_dir():
        raise FileNotFoundError(f"stage {opts.stage!r} needs the {prev!r} stage's checkpoint at {path}; "
                                f"run `fawam train --stage {prev}` first (or pass --init)")
    saved = read_config(path)
    if saved.get("stage") != prev:
        raise ValueError(f"{path} is a {saved.get('stage')!r}-stage checkpoint, stage {opts.stage!r} needs {prev!r}")
    expected = {"model": preset.to_dict(), "windows": windows.to_dict()}
    for section in compare:
        top, _, sub = section.partition(".")
        a = saved.get(top, {}).get(sub, {}) if sub else saved.get(top, {})
        b = expected[top][sub] if sub else expected[top]
        require_same_config(path, {section: a}, {section: b}, f"{section} configuration")
    load_modules(path, modules)
    return path, saved, read_normalizer(path)


# ---- the stages -----------------------------------------------------------------------------------

def build_stage(opts: RunOptions, progress=None) -> Stage:
    """The stage `opts.stage` names, by its row of the stage table (fawam.train.table)."""
    from fawam.train.table import stage_entry

    return stage_entry(opts.stage).build(opts, progress)


def latent_windows(opts, windows: WindowConfig, cfg: StageConfig, ae: ConvAutoencoder, train, held, vocab: int,
                   progress=None, latent=None, with_actions: bool = True):
    """What stages 1-2 and the VLAs train on: the windows of stage 0's cached latents (encoded
    now where missing), train and held-out (None without held-out episodes), the normaliser
    (the latent statistics given, else the training episodes'; with actions, the windows'
    action / proprio / wrench statistics) and the run summary's data lines."""
    cache = latent_cache(opts, windows, ae)
    latents = cache.ensure([r.path for r in train + held], encode_episode_fn(ae), progress)
    if latent is None:
        latent = latent_stats([latents[r.path] for r in train])
    normalizer = Normalizer({"latent": latent})
    train_data = LatentWindows(train, latents, windows, normalizer, vocab, cfg.anchor_stride, with_actions=with_actions)
    if with_actions:
        for name, stats in window_stats(train_data.timelines, windows,
                                        cfg.anchor_stride * windows.latent_stride).items():
            normalizer.add(name, stats)
    val_data = (LatentWindows(held, latents, windows, normalizer, vocab, 1, with_actions=with_actions)
                if held else None)
    info = {"latent_cache": str(cache.dir), "train_windows": len(train_data), "heldout_episodes": len(held)}
    return train_data, val_data, normalizer, info


def ae_stage(opts, progress=None) -> Stage:
    preset, windows, tp, cfg = resolve(opts)
    train, held, skipped = stage_episodes(opts, windows, preset.image_hw)
    torch.manual_seed(cfg.seed)
    ae = ConvAutoencoder(preset.autoencoder)
    train_pool = ImagePool(train, windows.cameras, cfg.ae_frame_stride, progress)
    val_pool = ImagePool(held, windows.cameras, cfg.ae_frame_stride * 4) if held else None
    config = base_config(opts, preset, windows, tp, cfg, train, held, skipped)

    def finish(trained: ConvAutoencoder, rank: int = 0, world: int = 1):
        # Every process encodes its share of the episodes (files are written atomically).
        cache = latent_cache(opts, windows, trained)
        paths = [r.path for r in train + held]
        cache.ensure(paths[rank::world], encode_episode_fn(trained), progress if rank == 0 else None)
        return {"latent_cache": str(cache.dir)}

    return Stage(name="ae", config=config, train_module=AETrain(ae), prefix="autoencoder", frozen={},
                 train_data=train_pool, val_data=val_pool, normalizer=None, cfg=cfg, finish=finish,
                 info={"train_images": len(train_pool), "heldout_episodes": len(held)})


def video_stage(opts, progress=None) -> Stage:
    preset, windows, tp, cfg = resolve(opts)
    train, held, skipped = stage_episodes(opts, windows, preset.image_hw)
    ae = ConvAutoencoder(preset.autoencoder)
    src, _, _ = load_previous(opts, "ae", preset, windows, {"autoencoder": ae}, ["model.autoencoder"])
    train_data, val_data, normalizer, info = latent_windows(opts, windows, cfg, ae, train, held,
                                                            preset.video.vocab_size, progress, with_actions=False)
    torch.manual_seed(cfg.seed)
    video = VideoDiT(preset.video)
    config = base_config(opts, preset, windows, tp, cfg, train, held, skipped)
    config["sources"] = {"ae": {"path": str(src), "weights": weights_id(ae.state_dict())}}
    return Stage(name="video", config=config, train_module=VideoTrain(video), prefix="video",
                 frozen={"autoencoder": ae}, train_data=train_data, val_data=val_data, normalizer=normalizer,
                 cfg=cfg, info=info)


def action_stage(opts, progress=None) -> Stage:
    preset, windows, tp, cfg = resolve(opts)
    train, held, skipped = stage_episodes(opts, windows, preset.image_hw)
    ae, video = ConvAutoencoder(preset.autoencoder), VideoDiT(preset.video)
    video_fields = ["model.autoencoder", "model.video", "windows.memory_frames", "windows.future_frames",
                    "windows.memory_stride", "windows.future_stride", "windows.cameras", "windows.tasks",
                    "windows.instruction_len"]
    src, saved, prev_norm = load_previous(opts, "video", preset, windows, {"autoencoder": ae, "video": video},
                                           video_fields)
    if prev_norm is None or "latent" not in prev_norm:
        raise ValueError(f"{src} has no latent statistics; it is not a finished video-stage checkpoint")
    train_data, val_data, normalizer, info = latent_windows(opts, windows, cfg, ae, train, held,
                                                            preset.video.vocab_size, progress,
                                                            latent=prev_norm.stats["latent"])
    torch.manual_seed(cfg.seed)
    action = ActionDiT(preset.action)
    config = base_config(opts, preset, windows, tp, cfg, train, held, skipped)
    config["sources"] = {**saved.get("sources", {}),
                         "video": {"path": str(src), "weights": weights_id(video.state_dict())}}
    keys = ("loss", "action", "force") if preset.action.predict_wrench else ("loss", "action")
    return Stage(name="action", config=config, train_module=ActionTrain(action, video), prefix="action",
                 frozen={"autoencoder": ae, "video": video}, train_data=train_data, val_data=val_data,
                 normalizer=normalizer, cfg=cfg, loss_keys=keys, info=info)
