"""Training data for the stages, and the step-indexed batches that make runs reproducible.

Every global batch is a pure function of (seed, step): `GlobalBatches.indices(step)` walks a
seeded permutation of the windows epoch by epoch (stages 0-2), `BalancedBatches.indices(step)`
draws as many intervention as non-intervention samples (stage 3), and `sample_seeds(seed, step, B)` gives each
sample of the batch its own noise seed. Each process takes its slice of the global batch, and
draws flow time and noise from its samples' own seeds, so

- N processes on a global batch compute the same samples, times and noise as 1 process does
  (the DDP test compares the loss curves), and
- a resumed run recomputes exactly the batches an uninterrupted run would have seen (the resume
  test compares the curves), without depending on the pickled state of a DataLoader.

The data sit in memory: stage 0 a pool of uint8 frames (every `ae_frame_stride`-th frame of each
view), stages 1-2 the cached latents (memory-mapped float16) plus each episode's timeline,
stage 3 the corrector's precomputed, normalised inputs (`TensorSet`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from fawam.data.instruction import tokenize_instruction
from fawam.data.normalize import Normalizer, Stats
from fawam.data.store import load_episode
from fawam.data.windows import EpisodeRef, EpisodeTimeline, WindowConfig, anchors


# ---- step-indexed batches ---------------------------------------------------------------------

class GlobalBatches:
    """indices(step) -> the global batch of `step` (epoch-wise seeded permutations of range(n))."""

    def __init__(self, n: int, batch_size: int, seed: int):
        if n < 1:
            raise ValueError("no training samples (is the store empty, or every episode held out / failed?)")
        self.n, self.batch_size, self.seed = int(n), int(batch_size), int(seed)
        self._perms: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perms:
            if len(self._perms) > 4:
                self._perms.pop(min(self._perms))
            self._perms[epoch] = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        return self._perms[epoch]

    def indices(self, step: int) -> np.ndarray:
        pos = step * self.batch_size + np.arange(self.batch_size)
        return np.array([self._perm(int(p // self.n))[p % self.n] for p in pos])

    def epoch(self, step: int) -> float:
        return step * self.batch_size / self.n


class BalancedBatches:
    """Batch `step` = `per_class` intervention + `per_class` non-intervention sample indices.

    Each class is an endless stream of seeded permutations of its indices (a sample is not seen
    twice before every sample of its class was seen once); the batch is a pure function of
    (seed, step), so a resumed run draws the batches the uninterrupted run would have. An epoch
    is as many batches as the samples fill (capped by `max_steps_per_epoch` when > 0)."""

    def __init__(self, gate: np.ndarray, per_class: int = 64, seed: int = 0, max_steps_per_epoch: int = 0):
        gate = np.asarray(gate)
        self.pos = np.flatnonzero(gate > 0.5)
        self.neg = np.flatnonzero(gate <= 0.5)
        if len(self.pos) == 0 or len(self.neg) == 0:
            raise ValueError(f"balanced batches need both classes: {len(self.pos)} intervention and "
                             f"{len(self.neg)} non-intervention samples")
        self.per_class, self.seed, self.max_steps_per_epoch = int(per_class), int(seed), int(max_steps_per_epoch)

    def steps_per_epoch(self) -> int:
        n = max(1, math.ceil((len(self.pos) + len(self.neg)) / (2 * self.per_class)))
        return min(n, self.max_steps_per_epoch) if self.max_steps_per_epoch > 0 else n

    def _take(self, idx: np.ndarray, cls: int, step: int) -> np.ndarray:
        n, k = len(idx), self.per_class
        pos = step * k + np.arange(k)                        # positions in the class's stream
        cycles, offs = pos // n, pos % n
        out = np.empty(k, np.int64)
        for c in np.unique(cycles):
            perm = np.random.default_rng([self.seed, cls, int(c)]).permutation(n)
            out[cycles == c] = idx[perm[offs[cycles == c]]]
        return out

    def batch(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(intervention indices [per_class], non-intervention indices [per_class])."""
        return self._take(self.pos, 1, step), self._take(self.neg, 0, step)

    def indices(self, step: int) -> np.ndarray:
        """The global batch [2 * per_class]: the intervention samples, then the others."""
        return np.concatenate(self.batch(step))

    def epoch(self, step: int) -> float:
        return step / self.steps_per_epoch()


def sample_seeds(seed: int, step: int, batch_size: int) -> np.ndarray:
    """One noise seed per sample of the global batch of `step`."""
    return np.random.default_rng([int(seed), int(step), 7]).integers(0, 2**62, batch_size, dtype=np.int64)


def per_sample_draws(seeds: torch.Tensor, shapes: list, alpha_dist: str = "uniform") -> list[torch.Tensor]:
    """For each sample's seed draw, in order, the tensors of `shapes`: a shape tuple gives N(0, I)
    noise of that per-sample shape, the string "alpha" a flow time. -> stacked [B, ...] tensors."""
    from fawam.models.flow import sample_alpha

    out = [[] for _ in shapes]
    for s in seeds.tolist():
        g = torch.Generator().manual_seed(int(s))
        for i, shape in enumerate(shapes):
            out[i].append(sample_alpha(1, g, alpha_dist)[0] if shape == "alpha" else torch.randn(shape, generator=g))
    return [torch.stack(x) for x in out]


# ---- stage 3: precomputed tensors -----------------------------------------------------------------

class TensorSet:
    """Named tensors with one row per sample; `collate(idx)` -> those rows."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        sizes = {len(v) for v in tensors.values()}
        if len(sizes) != 1:
            raise ValueError(f"tensors disagree on the number of samples: { {k: len(v) for k, v in tensors.items()} }")
        self.tensors = tensors

    def __len__(self) -> int:
        return len(next(iter(self.tensors.values())))

    def collate(self, idx) -> dict:
        i = torch.as_tensor(np.asarray(idx))
        return {k: v[i] for k, v in self.tensors.items()}


# ---- stage 0: image pool ------------------------------------------------------------------------

class ImagePool:
    """Frames of every camera of the given episodes: uint8 [N, 3, H, W]."""

    def __init__(self, refs: list[EpisodeRef], cameras, frame_stride: int = 4, progress=None):
        chunks = []
        it = progress(refs) if progress else refs
        for ref in it:
            images = load_episode(ref.path, images=True).images()
            for cam in cameras:
                if cam not in images:
                    raise ValueError(f"episode {ref.path} has no images for camera {cam!r}")
                chunks.append(torch.from_numpy(np.ascontiguousarray(images[cam][::frame_stride])))
        if not chunks:
            raise ValueError("no images: no episodes selected")
        self.images = torch.cat(chunks).permute(0, 3, 1, 2).contiguous()   # [N, 3, H, W]

    def __len__(self) -> int:
        return len(self.images)

    def collate(self, idx) -> dict:
        return {"images": self.images[torch.as_tensor(np.asarray(idx))]}


# ---- stages 1-2: latent windows --------------------------------------------------------------------

def normalize_latent_array(normalizer: Normalizer, x: np.ndarray) -> np.ndarray:
    """[..., C, h, w] -> per-channel standardised float32."""
    center, scale = normalizer.center_scale("latent")
    return ((x.astype(np.float32) - center[:, None, None].astype(np.float32))
            / scale[:, None, None].astype(np.float32))


def latent_stats(latents: list[np.ndarray], frame_stride: int = 4) -> Stats:
    """Per-channel statistics of [T, V, C, h, w] latent arrays (every `frame_stride`-th frame)."""
    xs = [np.moveaxis(np.asarray(a[::frame_stride], dtype=np.float32), 2, -1).reshape(-1, a.shape[2]) for a in latents]
    return Stats.of(np.concatenate(xs))


def window_stats(timelines: list[EpisodeTimeline], config: WindowConfig, anchor_stride: int = 1) -> dict[str, Stats]:
    """Statistics of the decoder's quantities over the training windows: `action` (in the chosen
    representation, valid chunk steps), `proprio` (every frame), `wrench` (every filtered sample)."""
    acts = []
    for tl in timelines:
        for t in anchors(tl.num_frames, anchor_stride):
            w = tl.window_at(int(t), config)
            acts.append(w["actions"][w["mask"] > 0])
    return {"action": Stats.of(np.concatenate(acts)),
            "proprio": Stats.of(np.concatenate([tl.proprio for tl in timelines])),
            "wrench": Stats.of(np.concatenate([tl.wrench_padded[tl.window:] for tl in timelines]))}


class LatentWindows:
    """Windows over cached latents; `collate(idx)` -> normalised tensors for stage 1 or 2."""

    def __init__(self, refs: list[EpisodeRef], latents: dict, config: WindowConfig, normalizer: Normalizer,
                 vocab_size: int, anchor_stride: int = 1, with_actions: bool = True):
        self.refs, self.config, self.normalizer = refs, config, normalizer
        self.with_actions = with_actions
        self.latents = [latents[r.path] for r in refs]
        s = self.stride = config.latent_stride              # latent row i = frame i * s
        self.timelines = [EpisodeTimeline.from_episode(load_episode(r.path, images=False), config.wrench_window)
                          for r in refs]
        for r, lat, tl in zip(refs, self.latents, self.timelines):
            if lat.shape[0] != -(-tl.num_frames // s) or lat.shape[1] != len(config.cameras):
                raise ValueError(f"latents of {r.path} have shape {lat.shape}, the episode has {tl.num_frames} "
                                 f"frames (every {s}-th cached) and {len(config.cameras)} cameras")
        self.task_ids = [config.tasks.index(r.task) for r in refs]
        self.instr = [tokenize_instruction(r.instruction, vocab_size, config.instruction_len) for r in refs]
        self.index = np.array([(e, t) for e, tl in enumerate(self.timelines)
                               for t in anchors(tl.num_frames, anchor_stride * s)], dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def collate(self, idx, raw: bool = False) -> dict:
        """Batch of windows idx. `raw` adds physical-unit fields for evaluation."""
        n, c = self.normalizer, self.config
        mem, fut, task, instr = [], [], [], []
        cols = {k: [] for k in ("wrench_window", "proprio", "actions", "future_wrench", "mask")}
        rawcols = {k: [] for k in ("actions_abs", "future_wrench", "current_wrench", "proprio", "mask")}
        for i in np.asarray(idx):
            e, t = self.index[int(i)]
            tl, lat = self.timelines[e], self.latents[e]
            w = tl.window_at(int(t), c)
            # Anchors and strides are multiples of s; a future frame clamped at the episode's last
            # frame maps to the last cached one (at most s - 1 frames earlier).
            mem.append(np.swapaxes(lat[w["memory_idx"] // self.stride], 0, 1))   # [V, K, C, h, w]
            fut.append(np.swapaxes(lat[w["future_idx"] // self.stride], 0, 1))   # [V, H, C, h, w]
            task.append(self.task_ids[e])
            instr.append(self.instr[e])
            if self.with_actions:
                cols["wrench_window"].append(n.normalize("wrench", w["wrench_window"]))
                cols["proprio"].append(n.normalize("proprio", w["proprio"]))
                cols["actions"].append(n.normalize("action", w["actions"]))
                cols["future_wrench"].append(n.normalize("wrench", w["future_wrench"]))
                cols["mask"].append(w["mask"])
            if raw:
                for k in rawcols:
                    rawcols[k].append(w[k])
        f32 = lambda xs: torch.as_tensor(np.stack(xs), dtype=torch.float32)  # noqa: E731
        out = {"memory": torch.from_numpy(normalize_latent_array(n, np.stack(mem))),
               "future": torch.from_numpy(normalize_latent_array(n, np.stack(fut))),
               "task_id": torch.as_tensor(task, dtype=torch.long),
               "instr": torch.as_tensor(np.stack(instr), dtype=torch.long)}
        if self.with_actions:
            out.update({k: f32(v) for k, v in cols.items()})
        if raw:
            out["raw"] = {k: np.stack(v) for k, v in rawcols.items()}
        return out
