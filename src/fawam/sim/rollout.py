"""Run a scripted expert in a task environment: the loop shared by collection and benchmarks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fawam.sim import make_env, make_expert


def expert_seed(seed: int) -> int:
    """The expert's own seed (its geometry-estimate noise) for an episode seed: fixed, so that
    benchmarks and collections of the same seed see the same expert."""
    return 10_000_019 * (seed + 1) % (2**31)


def run_expert_episode(env, expert, seed: int, on_step: Callable[[dict, np.ndarray, dict], None] | None = None,
                       options: dict | None = None) -> dict:
    """One episode; `on_step(obs_before, action, info_after)` sees every control step."""
    obs, info = env.reset(seed=seed, options=options)
    expert.reset(obs, info)
    if on_step is not None:
        on_step(None, None, info)
    while True:
        action = expert.act(obs)
        obs_next, _, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(obs, action, info)
        obs = obs_next
        if terminated or truncated:
            return info


def expert_success_rate(task: str, mode: str, seeds, render: bool = False, perturbation: bool = False) -> list[dict]:
    """Per-episode outcome records of the `mode` expert on `task` over `seeds`."""
    env = make_env(task, render=render, perturbation=perturbation)
    out = []
    for seed in seeds:
        expert = make_expert(task, env, mode=mode, seed=expert_seed(seed))
        info = run_expert_episode(env, expert, seed)
        out.append({"seed": int(seed), "success": bool(info["success"]), "failure_reason": info["failure_reason"],
                    "duration_s": float(info["t_s"]), "progress": float(info["progress"]),
                    "max_contact_force_n": float(info["max_contact_force_n"])})
    env.close()
    return out
