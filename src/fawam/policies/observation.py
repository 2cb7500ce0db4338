"""What every learned chunk policy checks on its way in and out: the observation (keys, shapes,
dtypes, finiteness, plausibility against the training statistics, the task) and a finite chunk.

FawamPolicy and VlaPolicy read the same observation and refuse the same inputs, so the checks
live here once: a ValueError naming the offending key, or `NonFiniteOutputError` for a chunk
that comes out NaN or inf (it is never returned).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from fawam.data.normalize import Normalizer

OBS_KEYS = ("images", "wrench", "proprio", "instruction")
PROPRIO_DIM = 12


class NonFiniteOutputError(ValueError):
    """The networks produced NaN or inf for an accepted observation; the chunk is not returned."""


def check_policy_setup(instructions: dict, tasks: tuple, normalizer: Normalizer, input_limit_scales: float) -> None:
    """What a chunk policy is built from: the trained tasks (the instructions' keys) non-empty and in
    the task vocabulary, a positive input limit, and the statistics its inputs and outputs need."""
    if not instructions:
        raise ValueError("the policy records no trained task (instructions is empty): it cannot name a task id")
    unknown = sorted(set(instructions) - set(tasks))
    if unknown:
        raise ValueError(f"instructions name task(s) {unknown} outside the task vocabulary {list(tasks)}")
    if not input_limit_scales > 0:
        raise ValueError(f"input_limit_scales must be > 0 (math.inf disables the check), got {input_limit_scales}")
    for name in ("latent", "action", "proprio", "wrench"):
        if name not in normalizer:
            raise ValueError(f"the normaliser has no {name!r} statistics (have {normalizer.names()})")


def check_image(img: np.ndarray, camera: str) -> np.ndarray:
    """uint8 [0, 255] or float in [0, 1]; any other dtype (int64, bool) has no agreed scale."""
    if img.dtype == np.uint8:
        return img
    if img.dtype.kind != "f":
        raise ValueError(f"obs['images'][{camera!r}] has dtype {img.dtype}; give uint8 [0, 255] or float in [0, 1]")
    if img.min() < 0 or img.max() > 1:
        raise ValueError(f"obs['images'][{camera!r}] is float outside [0, 1] (give uint8 or [0, 1] floats)")
    return img


def require_finite(chunk: np.ndarray | None, what: str) -> np.ndarray | None:
    if chunk is not None and not np.all(np.isfinite(chunk)):
        steps = sorted({int(i) for i in np.argwhere(~np.isfinite(chunk))[:, 0]})
        raise NonFiniteOutputError(f"the policy's {what} contains NaN or inf (at steps {steps[:8]}); "
                                   "it is not returned")
    return chunk


def _array(value, key: str, shape: tuple) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise ValueError(f"obs[{key}] must be a numeric array, got dtype {arr.dtype}")
    if tuple(arr.shape) != tuple(shape):
        raise ValueError(f"obs[{key}] has shape {tuple(arr.shape)}, expected {tuple(shape)}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"obs[{key}] contains NaN or inf")
    return arr


def check_observation(obs, cameras: tuple, image_hw: tuple, wrench_window: int, normalizer: Normalizer,
                      input_limit_scales: float, instructions: dict[str, str]) -> dict:
    """Validate an observation; return its arrays and the task it names (obs['task'], or the
    trained task whose instruction it is). Errors name the offending key."""
    if not isinstance(obs, Mapping):
        raise ValueError(f"the observation must be a dict with keys {list(OBS_KEYS)}, got {type(obs).__name__}")
    missing = [k for k in OBS_KEYS if k not in obs]
    if missing:
        raise ValueError(f"the observation is missing key(s) {missing} (needs {list(OBS_KEYS)})")
    images = obs["images"]
    if not isinstance(images, Mapping):
        raise ValueError(f"obs['images'] must be a dict camera -> [H, W, 3] image, got {type(images).__name__}")
    cams = [c for c in cameras if c not in images]
    if cams:
        raise ValueError(f"obs['images'] is missing camera(s) {cams} (needs {list(cameras)})")
    H, W = image_hw
    out = {"images": {c: check_image(_array(images[c], f"'images'][{c!r}", (H, W, 3)), c) for c in cameras}}
    out["wrench"] = _array(obs["wrench"], "'wrench'", (wrench_window, 6))
    out["proprio"] = _array(obs["proprio"], "'proprio'", (PROPRIO_DIM,))
    for key in ("wrench", "proprio"):
        normalizer.check_plausible(key, out[key], input_limit_scales, f"obs[{key!r}]")
    instr = obs["instruction"]
    if not isinstance(instr, str) or not instr.strip():
        raise ValueError(f"obs['instruction'] must be a non-empty string, got {instr!r}")
    task = obs.get("task")
    if isinstance(task, str) and not task:
        task = None
    if task is not None and not (isinstance(task, str) and task in instructions):
        raise ValueError(f"obs['task'] {task!r} is not a task this policy was trained on ({sorted(instructions)})")
    task = task or {v: k for k, v in instructions.items()}.get(instr)
    if task is None:
        raise ValueError(f"obs['instruction'] {instr!r} is not one this policy was trained on "
                         f"({sorted(instructions.values())}); pass obs['task'] to name the task")
    out["instruction"], out["task"] = instr, task
    return out
