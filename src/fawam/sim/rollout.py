"""Run a scripted expert in a task environment: the loop shared by collection and benchmarks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fawam.sim import make_env, make_expert


def expert_seed(seed: int) -> int:
    """The expert's own seed (its geometry-estimate noise) for an episode seed: fixed, so that
    benchmarks and collections of the same seed see the same expert."""
    return 10_000_019 * (seed + 1) % (2**31)


class ActionNoise:
    """Noise injected into the executed expert command (DART, Laskey et al. 2017): an
    Ornstein-Uhlenbeck offset of the target position, std `std_m` per axis, correlation time
    `tau_s`, seeded. The demonstration records the expert's own command as the label, so the data
    shows states a policy drifts into and the expert's way back from them."""

    def __init__(self, std_m: float, tau_s: float, seed: int, dt_s: float):
        if std_m < 0 or tau_s <= 0:
            raise ValueError(f"action noise needs std_m >= 0 and tau_s > 0, got {std_m}, {tau_s}")
        self.std_m, self.decay = std_m, float(np.exp(-dt_s / tau_s))
        self.rng = np.random.default_rng([int(seed), 0xDA27])
        self.offset = self.rng.normal(0.0, std_m, 3)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        out = np.array(action, dtype=np.float64)
        out[:3] += self.offset
        self.offset = self.decay * self.offset + np.sqrt(1.0 - self.decay**2) * self.rng.normal(0.0, self.std_m, 3)
        return out


def run_expert_episode(env, expert, seed: int, on_step: Callable[..., None] | None = None,
                       options: dict | None = None, noise: ActionNoise | None = None) -> dict:
    """One episode; `on_step(obs_before, action, info_after)` sees every control step. With
    `noise` the env executes noise(action) and on_step also gets `executed_action=`."""
    obs, info = env.reset(seed=seed, options=options)
    expert.reset(obs, info)
    if on_step is not None:
        on_step(None, None, info)
    while True:
        action = expert.act(obs)
        executed = action if noise is None else noise(action)
        obs_next, _, terminated, truncated, info = env.step(executed)
        if on_step is not None:
            on_step(obs, action, info, **({} if noise is None else {"executed_action": executed}))
        obs = obs_next
        if terminated or truncated:
            return info


def expert_success_rate(task: str, mode: str, seeds, render: bool = False, perturbation: bool = False,
                        **env_overrides) -> list[dict]:
    """Per-episode outcome records of the `mode` expert on `task` over `seeds` (`env_overrides`:
    SimConfig fields, e.g. suite_version="v0")."""
    env = make_env(task, render=render, perturbation=perturbation, **env_overrides)
    out = []
    for seed in seeds:
        expert = make_expert(task, env, mode=mode, seed=expert_seed(seed))
        info = run_expert_episode(env, expert, seed)
        out.append({"seed": int(seed), "success": bool(info["success"]), "failure_reason": info["failure_reason"],
                    "duration_s": float(info["t_s"]), "progress": float(info["progress"]),
                    "max_contact_force_n": float(info["max_contact_force_n"])})
    env.close()
    return out
