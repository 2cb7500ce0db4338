"""The simulated contact-rich task suite (SPEC section 3): tasks, experts, registry."""

from __future__ import annotations

import importlib

import gymnasium as gym

from fawam.suite import TASK_NAMES


def _task_entry(task: str) -> tuple[str, str, str, str]:
    """(module, env class, expert class, gymnasium id) of a task, by the suite's naming rule:
    `pivot_box` lives in fawam.sim.tasks.pivot_box as PivotBoxEnv and PivotBoxExpert."""
    camel = "".join(word.capitalize() for word in task.split("_"))
    return f"fawam.sim.tasks.{task}", f"{camel}Env", f"{camel}Expert", f"fawam/{camel}-v0"


TASKS: dict[str, tuple[str, str, str, str]] = {task: _task_entry(task) for task in TASK_NAMES}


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
    """Register the four Gymnasium ids (idempotent). The entry points are strings, so MuJoCo and
    the task modules load only when `gym.make` builds an env; `import fawam` calls this."""
    for name, (mod, cls, _, gym_id) in TASKS.items():
        if gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point=f"{mod}:{cls}", max_episode_steps=None)
