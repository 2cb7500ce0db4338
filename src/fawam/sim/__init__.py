"""The simulated contact-rich task suite (SPEC section 3): tasks, experts, registry."""

from __future__ import annotations

import importlib

import gymnasium as gym

from fawam.suite import DEFAULT_SUITE_VERSION, SUITE_VERSIONS, TASK_NAMES


def _task_entry(task: str) -> tuple[str, str, str, str]:
    """(module, env class, expert class, gymnasium id of the default suite version) of a task, by
    the suite's naming rule: `pivot_box` lives in fawam.sim.tasks.pivot_box as PivotBoxEnv and
    PivotBoxExpert, registered as fawam/PivotBox-v1 (the FR3 arm) and fawam/PivotBox-v0."""
    camel = "".join(word.capitalize() for word in task.split("_"))
    return f"fawam.sim.tasks.{task}", f"{camel}Env", f"{camel}Expert", f"fawam/{camel}-{DEFAULT_SUITE_VERSION}"


TASKS: dict[str, tuple[str, str, str, str]] = {task: _task_entry(task) for task in TASK_NAMES}


def gym_id(task: str, version: str = DEFAULT_SUITE_VERSION) -> str:
    """The Gymnasium id of a task (by name) in a suite version."""
    return TASKS[task][3].rsplit("-", 1)[0] + f"-{version}"


def parse_task(task: str) -> tuple[str, str | None]:
    """(task name, suite version named by the id or None) for a task name or Gymnasium id."""
    if task in TASKS:
        return task, None
    for name in TASKS:
        for version in SUITE_VERSIONS:
            if task == gym_id(name, version):
                return name, version
    ids = [gym_id(t, v) for t in TASKS for v in SUITE_VERSIONS]
    raise ValueError(f"unknown task {task!r}; valid tasks: {list(TASKS)} (or ids {ids})")


def _resolve(task: str) -> tuple:
    task, _ = parse_task(task)
    mod, env_cls, expert_cls, gym_id_ = TASKS[task]
    module = importlib.import_module(mod)
    return task, getattr(module, env_cls), getattr(module, expert_cls), gym_id_


def env_class(task: str):
    return _resolve(task)[1]


def make_env(task: str, config=None, **overrides):
    """Build a task environment by name (`erase_whiteboard`) or Gymnasium id; an id names its
    suite version (`fawam/EraseWhiteboard-v0`: the floating tool)."""
    _, version = parse_task(task)
    if version is not None:
        overrides = {"suite_version": version, **overrides}
    return _resolve(task)[1](config, **overrides)


def make_expert(task: str, env, mode: str = "privileged", seed: int | None = None, **expert_overrides):
    from fawam.sim.experts import ExpertConfig

    return _resolve(task)[2](env, ExpertConfig(mode=mode, **expert_overrides), seed=seed)


# A task expert's plan where it changed since its first one. Demonstration stores record it (meta
# expert_plan) and a collection refuses to mix plans under one root. Pivot Box: the height found on
# the table in front of the end face, not on the box top (fawam.sim.tasks.pivot_box).
EXPERT_PLANS: dict[str, str] = {"pivot_box": "table_touch"}


def expert_plan(task: str) -> str | None:
    """The name of a task expert's current plan (EXPERT_PLANS; None: its first). Imports no task module."""
    return EXPERT_PLANS.get(parse_task(task)[0])


def register_envs() -> None:
    """Register each task's Gymnasium id in every suite version (idempotent). The entry points are
    strings, so MuJoCo and the task modules load only when `gym.make` builds an env; `import fawam`
    calls this."""
    for name, (mod, cls, _, _) in TASKS.items():
        for version in SUITE_VERSIONS:
            if gym_id(name, version) not in gym.registry:
                gym.register(id=gym_id(name, version), entry_point=f"{mod}:{cls}", max_episode_steps=None,
                             kwargs={"suite_version": version})
