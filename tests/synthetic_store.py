"""A small synthetic episode store for the training/policy tests: real store format, fake physics.

Each episode: a wrist pose sweeping in x with the seed, a target pose 1 cm below it (pressing),
a filtered wrench whose normal force follows the press, and three 96 x 128 camera images with a
bright square at the tool's position, so the autoencoder and the video model have something to
learn. Timestamps follow the recorder's convention (frame k at k/30 s, four wrench samples per
frame period, the sample at (k+1)/30 s being the last of action k's period).
"""

from __future__ import annotations

import numpy as np

from fawam.data.store import write_episode

INSTRUCTIONS = {"erase_whiteboard": "erase the ink from the whiteboard", "wipe_vase": "wipe the dirt off the vase"}


def synthetic_episode(task: str, index: int, seed: int, frames: int = 40, success: bool = True, hw=(96, 128)) -> dict:
    rng = np.random.default_rng(seed)
    k = np.arange(frames)
    t_frames = k / 30.0
    x = -0.1 + 0.2 * k / frames + 0.01 * rng.standard_normal()
    pose = np.zeros((frames, 6))
    pose[:, 0], pose[:, 2] = x, 0.2 + 0.005 * np.sin(k / 5.0 + seed)
    vel = np.gradient(pose, axis=0) * 30.0
    proprio = np.concatenate([pose, vel], 1).astype(np.float32)
    action = np.roll(pose, -1, axis=0)
    action[-1] = pose[-1]
    action[:, 2] -= 0.01                                                  # press 1 cm below
    n_w = 4 * frames - 1                                                 # last step ended early
    t_w = (np.arange(n_w) + 1) / 120.0
    filtered = np.zeros((n_w, 6))
    filtered[:, 2] = 8.0 + 2.0 * np.sin(t_w * 3.0 + seed)
    filtered[:, 0] = 0.5 * np.cos(t_w * 5.0)
    filtered[:, 3:] = 0.01 * rng.standard_normal((n_w, 3))
    H, W = hw
    images = {}
    for ci, cam in enumerate(("wrist", "front", "top")):
        img = np.full((frames, H, W, 3), 40 + 60 * ci, dtype=np.uint8)
        cols = ((pose[:, 0] + 0.1) / 0.2 * (W - 16)).astype(int).clip(0, W - 16)
        for f, c in enumerate(cols):
            img[f, 40:56, c:c + 16] = (250, 200, 30)
        images[f"image.{cam}"] = img
    meta = {"task": task, "episode_index": index, "seed": seed, "success": success, "num_frames": frames,
            "instruction": INSTRUCTIONS.get(task, task.replace("_", " ")), "kind": "demonstration"}
    return {"meta": meta, "rates_hz": {"wrench": 120.0, "frames": 30.0},
            "streams": {"wrench": {"t_s": t_w, "raw": filtered + 0.1, "filtered": filtered,
                                   "contact_force_n": filtered[:, 2].copy()},
                        "frames": {"t_s": t_frames, "proprio": proprio, "action": action, **images}}}


def write_synthetic_store(root, tasks=("erase_whiteboard",), seeds=(0, 1, 2, 9), frames: int = 40,
                          failed_seeds=()) -> list:
    """Seeds ending in 9 are held out (WindowConfig.heldout_every = 10); `failed_seeds` are written as failures."""
    paths = []
    for task in tasks:
        for i, seed in enumerate(seeds):
            ep = synthetic_episode(task, i, seed, frames, success=seed not in failed_seeds)
            paths.append(write_episode(root, ep, fsync=False))
    return paths
