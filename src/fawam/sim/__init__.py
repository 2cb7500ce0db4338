"""The simulated contact-rich task suite (SPEC section 3): tasks, experts, registry."""

from __future__ import annotations

import importlib

import gymnasium as gym

# task name -> (module, env class, expert class, gymnasium id)
TASKS: dict[str, tuple[str, str, str, str]] = {
    "erase_whiteboard": ("fawam.sim.tasks.erase_whiteboard", "EraseWhiteboardEnv", "EraseWhiteboardExpert",
                         "fawam/EraseWhiteboard-v0"),
    "peel_cucumber": ("fawam.sim.tasks.peel_cucumber", "PeelCucumberEnv", "PeelCucumberExpert",
                      "fawam/PeelCucumber-v0"),
    "pivot_box": ("fawam.sim.tasks.pivot_box", "PivotBoxEnv", "PivotBoxExpert", "fawam/PivotBox-v0"),
    "wipe_vase": ("fawam.sim.tasks.wipe_vase", "WipeVaseEnv", "WipeVaseExpert", "fawam/WipeVase-v0"),
}
TASK_NAMES = tuple(TASKS)


def _resolve(task: str) -> tuple:
    if task not in TASKS:
        ids = [v[3] for v in TASKS.values()]
        for name, v in TASKS.items():
            if task == v[3]:
                task = name
                break
        else:
            raise ValueError(f"unknown task {task!r}; valid tasks: {list(TASKS)} (or ids {ids})")
    mod, env_cls, expert_cls, gym_id = TASKS[task]
    module = importlib.import_module(mod)
    return task, getattr(module, env_cls), getattr(module, expert_cls), gym_id


def env_class(task: str):
    return _resolve(task)[1]


def make_env(task: str, config=None, **overrides):
    """Build a task environment by name (`erase_whiteboard`) or gymnasium id."""
    return _resolve(task)[1](config, **overrides)


def make_expert(task: str, env, mode: str = "privileged", seed: int | None = None, **expert_overrides):
    from fawam.sim.experts import ExpertConfig

    return _resolve(task)[2](env, ExpertConfig(mode=mode, **expert_overrides), seed=seed)


def register_envs() -> None:
    for name, (mod, cls, _, gym_id) in TASKS.items():
        if gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point=f"{mod}:{cls}", max_episode_steps=None)


register_envs()
