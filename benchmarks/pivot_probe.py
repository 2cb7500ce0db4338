"""Can the box's end face be read from what a FAWAM checkpoint's action decoder reads? A linear
probe (ridge regression, 5-fold cross-validated, the best of a few penalties) from the features of
the first frame of Pivot Box episodes to the true x of the box's pushed end face. The features are
stage 0's latents of the three views and each video block's hidden states (GE-Act style: the
decoder reads them block by block; fawam.policies.fawam_policy). The future frames are zeros at
alpha 0, and the memory repeats frame 0, as at an episode's first chunk. The baseline is the
face's spread over the episodes: a probe near it reads nothing.

    python benchmarks/pivot_probe.py --policy runs/reproduce_compact_v1/runs/action/final --episodes 200

Seeds 2,000,000.. by default, apart from the training (0..) and evaluation (1,000,000..) seeds.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from fawam.policies.load import load_policy, policy_image_size
from fawam.sim import make_env
from fawam.sim.tasks.pivot_box import BOX_HALF

PENALTIES = (1e-1, 1.0, 10.0, 1e2, 1e3, 1e4, 1e5)


def cv_rmse(X: np.ndarray, y: np.ndarray, folds: int = 5) -> float:
    """The cross-validated RMSE of kernel ridge regression on standardised X (the best penalty)."""
    X = (X - X.mean(0)) / (X.std(0) + 1e-6)
    parts = np.array_split(np.arange(len(y)), folds)
    best = np.inf
    for lam in PENALTIES:
        sq = []
        for test in parts:
            train = np.setdiff1d(np.arange(len(y)), test)
            Xt, mean = X[train], y[train].mean()
            coef = np.linalg.solve(Xt @ Xt.T + lam * np.eye(len(train)), y[train] - mean)
            sq.append((X[test] @ (Xt.T @ coef) + mean - y[test]) ** 2)
        best = min(best, float(np.sqrt(np.concatenate(sq).mean())))
    return best


@torch.inference_mode()
def first_frame_features(policy, obs) -> tuple[np.ndarray, list[np.ndarray]]:
    o = policy.check(obs)
    latents = policy.encode_images(o["images"])                               # [V, C, h, w]
    memory = torch.stack([latents] * policy.windows.memory_frames, dim=1)[None]
    task_id, instr = policy.task_inputs(o, policy.preset.video.vocab_size)
    V, _, C, h, w = memory.shape[1:]
    future = torch.zeros((1, V, policy.windows.future_frames, C, h, w))
    hidden = policy.video.hidden_states(memory, task_id, instr, future_noisy=future, alpha=torch.zeros(1))
    return latents.numpy().ravel(), [block.numpy().ravel() for block in hidden]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a FAWAM checkpoint (fawam train --stage action)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--first-seed", type=int, default=2_000_000)
    args = p.parse_args()
    size = policy_image_size(args.policy)
    if size is None:
        p.error("--policy must be a checkpoint that reads images")
    env = make_env("pivot_box", render=True, image_width=int(size[0]), image_height=int(size[1]))
    policy = load_policy(args.policy, env)
    if not hasattr(policy, "video"):
        p.error(f"{args.policy} has no video model (a FAWAM or GE-Act checkpoint is needed)")
    face, latents, blocks = [], [], []
    for seed in range(args.first_seed, args.first_seed + args.episodes):
        obs, _ = env.reset(seed=seed)
        face.append(float(env.unwrapped.geometry()["box_pos"][0] + BOX_HALF[0]))
        policy.reset(seed)
        lat, hid = first_frame_features(policy, obs)
        latents.append(lat)
        blocks.append(hid)
    y = np.array(face)
    print(f"{args.episodes} episodes: the end face's x spreads {1000 * y.std():.1f} mm (std)")
    print(f"stage 0 latents of the current frame, {latents[0].size} features: probe RMSE {1000 * cv_rmse(np.array(latents), y):.1f} mm")
    for b in range(len(blocks[0])):
        X = np.array([h[b] for h in blocks])
        print(f"video block {b}'s hidden states, {X.shape[1]} features: probe RMSE {1000 * cv_rmse(X, y):.1f} mm")


if __name__ == "__main__":
    main()
