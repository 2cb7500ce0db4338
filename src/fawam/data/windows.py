"""Training windows cut from multi-rate episodes (SPEC 4): what one sample of stages 1 and 2 sees.

For an anchor frame t (an observation at time t_s[t]) a window holds

    wrench_window  [H_f, 6]   the last H_f = 60 filtered wrench samples measured up to t_s[t]
                              (0.5 s at 120 Hz), zero-padded at the front early in an episode,
                              exactly as the env's `obs["wrench"]` (tests/test_windows.py checks it)
    proprio        [12]       wrist pose [x, y, z, rx, ry, rz] + velocity at frame t
    actions        [T, 6]     the chunk a_t .. a_{t+T-1} (frames/action[k] is applied after frame k)
    future_wrench  [T, 6]     the filtered wrench at the end of each action's period, i.e. the
                              sample at t_s[k + 1] for action k: the 120 Hz stream subsampled to the
                              30 Hz action times, so W_j is the contact consequence of A_j
    mask           [T]        1 for steps inside the episode; later steps repeat the last action
                              and wrench and are left out of the loss
    memory_idx     [K]        frames t - (K-1-i) * memory_stride (clamped at 0) for the video model
    future_idx     [H]        frames t + (j+1) * future_stride (clamped at the last frame)

Choices the paper leaves open (SPEC 5), made here and saved with every checkpoint:

- Chunk length T = 30 steps = 1 s at 30 Hz: one chunk per query of the 1 Hz action model.
- Action representation `delta` (default): every target pose of the chunk minus the *current*
  wrist pose q_t[:6] (chunk-relative, as in diffusion policy / UMI's relative trajectories). The
  absolute target pose varies with the task variation (board height, inclination) by centimetres,
  the chunk's offsets from the current pose far less, so the normalised targets concentrate on
  what the decoder must actually choose (how far to press, where to move next). The pressing
  depth is still explicit: the expert commands a target below the surface and the delta carries
  it. Rotations are Euler angles and are differenced component-wise (their excursions are a few
  degrees). `absolute` is kept as an option (`--action-repr absolute`). Measured at the small
  preset, same stages 0-1, same steps, 240 held-out windows with paired noise
  (benchmarks/bench_world_model.py): position RMSE 6.5 mm with delta vs 8.6 mm absolute,
  rotation MSE 3.2e-4 vs 4.5e-4 rad^2 (wrench MSE 1.24 vs 1.07 N^2, slightly better absolute).
- Memory stride = the policy's call period (30 frames = one chunk): at inference the policy's K
  memory frames are the observations of its own current and previous K-1 calls, so training uses
  the same spacing. Future stride = T // H, so the H future frames tile the chunk (15, 30 at the
  small preset) and the world model predicts what the decoded actions lead to.
- H_f = 60 filtered samples, the sim's 10 Hz Butterworth output (the same filter online).
- Training uses successful demonstrations only; held-out episodes are those whose seed satisfies
  seed % heldout_every == heldout_every - 1 (10 % by default), so train and held-out seeds are
  disjoint and adding episodes later never moves an episode from one side to the other.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fawam.data.store import Episode, EpisodeStore
from fawam.suite import CAMERAS, TASK_NAMES

ACTION_REPRS = ("delta", "absolute")
POSE_DIM = 6


@dataclass
class WindowConfig:
    chunk_len: int = 30             # T: 1 s of 30 Hz actions per chunk (1 Hz action model)
    memory_frames: int = 2          # K
    future_frames: int = 2          # H
    memory_stride: int = 30         # frames between memory frames = the policy's call period
    future_stride: int = 15         # frames between future frames; H * stride = T tiles the chunk
    wrench_window: int = 60         # H_f: 0.5 s of 120 Hz filtered wrench
    action_repr: str = "delta"      # "delta" (target pose - current pose) or "absolute"
    cameras: tuple = CAMERAS
    tasks: tuple = TASK_NAMES       # task ids of the task embedding (the store may hold any subset)
    heldout_every: int = 10         # seed % heldout_every == heldout_every - 1 -> held out
    successful_only: bool = True
    instruction_len: int = 16       # token ids per instruction
    latent_stride: int = 1          # latents are cached for every n-th frame only; anchors and the
                                    # memory / future strides are multiples of it (small: 3 = 0.1 s,
                                    # which cuts stage 0's encoding time by 3 and loses no window spacing)

    def validate(self) -> None:
        for name in ("chunk_len", "memory_frames", "future_frames", "memory_stride", "future_stride",
                     "wrench_window", "heldout_every", "instruction_len", "latent_stride"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"WindowConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.memory_stride % self.latent_stride or self.future_stride % self.latent_stride:
            raise ValueError(f"memory_stride {self.memory_stride} and future_stride {self.future_stride} must be "
                             f"multiples of latent_stride {self.latent_stride}")
        if self.action_repr not in ACTION_REPRS:
            raise ValueError(f"WindowConfig.action_repr {self.action_repr!r} not in {ACTION_REPRS}")
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"WindowConfig.cameras {self.cameras} must be distinct and non-empty")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "WindowConfig":
        d = dict(d)
        for k in ("cameras", "tasks"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


# ---- action representation ------------------------------------------------------------------------

def to_representation(actions_abs: np.ndarray, pose: np.ndarray, repr_: str) -> np.ndarray:
    """Absolute target poses [..., T, 6] -> the decoder's representation, given the current pose [..., 6]."""
    if repr_ == "absolute":
        return np.asarray(actions_abs, dtype=np.float64).copy()
    if repr_ == "delta":
        return np.asarray(actions_abs, dtype=np.float64) - np.asarray(pose, dtype=np.float64)[..., None, :POSE_DIM]
    raise ValueError(f"unknown action representation {repr_!r}; valid: {ACTION_REPRS}")


def from_representation(actions_repr: np.ndarray, pose: np.ndarray, repr_: str) -> np.ndarray:
    """Inverse of `to_representation`: the decoder's output -> absolute target poses."""
    if repr_ == "absolute":
        return np.asarray(actions_repr, dtype=np.float64).copy()
    if repr_ == "delta":
        return np.asarray(actions_repr, dtype=np.float64) + np.asarray(pose, dtype=np.float64)[..., None, :POSE_DIM]
    raise ValueError(f"unknown action representation {repr_!r}; valid: {ACTION_REPRS}")


# ---- episode selection --------------------------------------------------------------------------

def is_heldout(seed: int, heldout_every: int) -> bool:
    return int(seed) % int(heldout_every) == int(heldout_every) - 1


@dataclass
class EpisodeRef:
    path: Path
    task: str
    seed: int
    success: bool
    num_frames: int
    instruction: str
    suite_version: str | None = None   # the simulated suite's version; None: not simulated (imported)


def select_episodes(root, split: str, config: WindowConfig, tasks=None,
                    max_per_task: int | None = None, skipped: list | None = None) -> list[EpisodeRef]:
    """Episodes of the store for `split` in {"train", "heldout", "all"} (meta.json and file
    checksums verified, nothing decoded).

    Only successful episodes unless `config.successful_only` is False; `tasks` restricts the
    tasks (default: every task of the store that is in config.tasks). Damaged episodes are
    skipped with one CorruptEpisodeWarning naming them, so one bad episode never stops a run;
    `skipped`, if given, receives their (path, reason)."""
    if split not in ("train", "heldout", "all"):
        raise ValueError(f"split must be 'train', 'heldout' or 'all', got {split!r}")
    store = EpisodeStore(root)
    if not store.root.is_dir():
        raise FileNotFoundError(f"episode store {store.root} does not exist")
    names = list(tasks) if tasks else [t for t in store.tasks() if t in config.tasks]
    unknown = [t for t in names if t not in config.tasks]
    if unknown:
        raise ValueError(f"tasks {unknown} are not in the task vocabulary {list(config.tasks)}")

    def keep(meta: dict) -> bool:
        if config.successful_only and not meta.get("success", False):
            return False
        return split == "all" or (split == "heldout") == is_heldout(_seed(meta), config.heldout_every)

    out, per_task = [], {}
    for p, meta in store.scan(names, keep):
        task = p.parent.name
        if max_per_task is not None and per_task.get(task, 0) >= max_per_task:
            continue
        per_task[task] = per_task.get(task, 0) + 1
        out.append(EpisodeRef(p, task, _seed(meta), bool(meta.get("success", False)), int(meta["num_frames"]),
                              str(meta.get("instruction", task.replace("_", " "))), episode_suite_version(meta)))
    if skipped is not None:
        skipped += store.skipped
    return out


def episode_suite_version(meta: dict) -> str | None:
    """The suite version an episode was simulated in (its sim_config's; one recorded before the
    suite had versions was v0); None for an episode not simulated here (a LeRobot import)."""
    sim = meta.get("sim_config")
    return None if not isinstance(sim, dict) else str(sim.get("suite_version", "v0"))


def suite_version_of(refs: list[EpisodeRef]) -> str | None:
    """The one suite version of a training set's episodes; mixing versions is refused."""
    versions = sorted({r.suite_version for r in refs}, key=str)
    if len(versions) > 1:
        raise ValueError(f"the episodes mix suite versions {versions}: train on one version's store")
    return versions[0] if versions else None


def _seed(meta: dict) -> int:
    return int(meta.get("seed", meta["episode_index"]))


# ---- windows -----------------------------------------------------------------------------------

@dataclass
class EpisodeTimeline:
    """The non-image arrays of one episode, with the wrench aligned to the 30 Hz frames."""

    task: str
    seed: int
    instruction: str
    proprio: np.ndarray             # [T, 12]
    action: np.ndarray              # [T, 6] absolute target poses
    wrench_padded: np.ndarray       # [H_f + N, 6]: H_f zero rows, then the N filtered samples
    obs_count: np.ndarray           # [T] filtered samples measured up to frame k's observation
    after_index: np.ndarray         # [T] index (into the N samples) of the last sample of action k's period, -1 if none
    window: int = field(default=60)

    @property
    def num_frames(self) -> int:
        return len(self.proprio)

    @classmethod
    def from_episode(cls, ep: Episode, window: int = 60) -> "EpisodeTimeline":
        f, w = ep.frames, ep.wrench
        frame_t, wrench_t = np.asarray(f["t_s"], np.float64), np.asarray(w["t_s"], np.float64)
        frame_dt = 1.0 / ep.rate_hz("frames")
        tol = 0.25 / ep.rate_hz("wrench")               # timestamps are float sums of periods
        obs_count = np.searchsorted(wrench_t, frame_t + tol, side="right")
        after = np.searchsorted(wrench_t, frame_t + frame_dt + tol, side="right") - 1
        filtered = np.asarray(w["filtered"], np.float64)
        padded = np.concatenate([np.zeros((window, filtered.shape[1])), filtered])
        return cls(task=ep.task, seed=int(ep.meta.get("seed", ep.index)),
                   instruction=str(ep.meta.get("instruction", ep.task.replace("_", " "))),
                   proprio=np.asarray(f["proprio"], np.float64), action=np.asarray(f["action"], np.float64),
                   wrench_padded=padded, obs_count=obs_count, after_index=after, window=window)

    def wrench_window(self, t: int) -> np.ndarray:                   # [H_f, 6]
        n = int(self.obs_count[t])
        return self.wrench_padded[n:n + self.window]

    def wrench_after(self, k: np.ndarray) -> np.ndarray:             # [len(k), 6]
        return self.wrench_padded[self.window + self.after_index[k]]  # index -1 -> a zero row

    def window_at(self, t: int, config: WindowConfig) -> dict:
        """The window anchored at frame t (physical units, numpy)."""
        T, n = config.chunk_len, self.num_frames
        if not 0 <= t < n:
            raise IndexError(f"anchor frame {t} outside the episode's {n} frames")
        steps = t + np.arange(T)
        mask = steps < n
        k = np.minimum(steps, n - 1)                                  # pad by repeating the last step
        pose = self.proprio[t, :POSE_DIM]
        K, H = config.memory_frames, config.future_frames
        return {
            "wrench_window": self.wrench_window(t),
            "current_wrench": self.wrench_window(t)[-1],
            "proprio": self.proprio[t],
            "actions": to_representation(self.action[k], pose, config.action_repr),
            "actions_abs": self.action[k],
            "future_wrench": self.wrench_after(k),
            "mask": mask.astype(np.float32),
            "memory_idx": np.maximum(t - (K - 1 - np.arange(K)) * config.memory_stride, 0),
            "future_idx": np.minimum(t + (np.arange(H) + 1) * config.future_stride, n - 1),
        }


def anchors(num_frames: int, stride: int = 1) -> np.ndarray:
    """Anchor frames of an episode: every `stride`-th frame (any frame can start a chunk)."""
    return np.arange(0, num_frames, max(1, int(stride)))
