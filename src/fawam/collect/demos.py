"""Scripted-expert demonstrations into the episode store, in parallel and resumably (fawam.collect.pool).

    fawam collect --task erase_whiteboard --episodes 90 --root data/demos --workers 2
    fawam collect --preset small --root data/demos

The expert acts once per 30 Hz step (fawam.sim.rollout.run_expert_episode: the demonstrator,
not a chunk policy). Failed expert episodes are kept (success=false); the training loader
filters them.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from fawam.collect.pool import collect_episodes, summary_notes
from fawam.presets import COLLECT_PRESETS, get_preset
from fawam.sim import TASK_NAMES, expert_plan
from fawam.sim.experts import EXPERT_MODES
from fawam.sim.rollout import expert_seed  # imports no mujoco: the parent never does
from fawam.suite import DEFAULT_SUITE_VERSION

DEFAULT_ROOT = "data/demos"
ACTION_NOISE_TAU_S = 0.5   # correlation time of the injected noise: drifts, not jitter


@dataclass(frozen=True)
class DemoJob:
    """What every worker needs; picklable, sent once to each worker."""

    task: str
    root: str
    first_seed: int
    mode: str
    image_width: int
    image_height: int
    perturbation: bool
    provenance: dict
    action_noise_m: float = 0.0     # DART: std of the OU offset on the executed position (0: none)
    suite_version: str = DEFAULT_SUITE_VERSION

    def make_env(self):
        from fawam.sim import make_env

        return make_env(self.task, image_width=self.image_width, image_height=self.image_height,
                        perturbation=self.perturbation, run_on=True, suite_version=self.suite_version)

    def run_episode(self, env, index: int) -> dict:
        return collect_demo_episode(env, self, index)

    def expected_meta(self, index: int) -> dict:
        return {"seed": self.first_seed + index, "expert_mode": self.mode, "perturbation": self.perturbation,
                "suite_version": self.suite_version,
                "image_size": {"width": self.image_width, "height": self.image_height},
                **({"action_noise_m": self.action_noise_m} if self.action_noise_m else {}),  # older stores: none
                **self.plan_meta()}

    def plan_meta(self) -> dict:
        """The expert's plan where its task's changed since the first (fawam.sim.EXPERT_PLANS)."""
        plan = expert_plan(self.task)
        return {"expert_plan": plan} if plan else {}

    def summary_extra(self, metas: list[dict]) -> dict:
        return {}


def collect_demo_episode(env, job: DemoJob, index: int) -> dict:
    """Run the expert for episode `index` in `env` and write it; return its summary record."""
    import mujoco

    from fawam.data.recorder import Recorder
    from fawam.data.store import write_episode
    from fawam.sim import make_expert
    from fawam.suite import CONTROL_HZ, WRENCH_HZ
    from fawam.sim.rollout import ActionNoise, run_expert_episode

    seed = job.first_seed + index
    t0 = time.perf_counter()
    expert = make_expert(job.task, env, mode=job.mode, seed=expert_seed(seed))
    std_m = job.action_noise_m * env.unwrapped.action_noise_scale     # the task scales it (Pivot Box: 1/3)
    noise = ActionNoise(std_m, ACTION_NOISE_TAU_S, seed, env.unwrapped.dt_s) if std_m > 0 else None
    meta = {"task": job.task, "provenance": {**job.provenance, "mujoco_version": mujoco.__version__},
            "expert_seed": expert_seed(seed), "action_noise_m": job.action_noise_m, "action_noise_std_m": std_m,
            **job.plan_meta()}
    rec = Recorder(env, seed=seed, mode=job.mode, index=index, meta=meta, wrench_hz=WRENCH_HZ, frame_hz=CONTROL_HZ)
    run_expert_episode(env, expert, seed, on_step=rec, noise=noise)
    t_sim = time.perf_counter() - t0
    episode = rec.episode()
    path = write_episode(job.root, episode)
    m = episode["meta"]
    return {"index": index, "seed": seed, "success": m["success"], "failure_reason": m["failure_reason"],
            "duration_s": m["duration_s"], "sim_s": t_sim, "write_s": time.perf_counter() - t0 - t_sim,
            "path": str(path)}


def collect(task: str, episodes: int, root: str | os.PathLike, workers: int = 2, first_seed: int = 0,
            mode: str = "privileged", image_width: int = 128, image_height: int = 96,
            perturbation: bool = False, progress: bool = True, repair: bool = False,
            action_noise_m: float = 0.0, suite_version: str = DEFAULT_SUITE_VERSION) -> dict:
    """Collect demonstrations 0..episodes-1 of `task` under `root`, skipping complete ones
    (`repair`: damaged ones are removed and collected again)."""
    from fawam.data.store import provenance
    from fawam.sim import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if mode not in EXPERT_MODES:
        raise ValueError(f"unknown expert mode {mode!r}; valid: {EXPERT_MODES}")
    if not 0.0 <= action_noise_m <= 0.02:
        raise ValueError(f"action_noise_m={action_noise_m} outside [0, 0.02] m")
    job = DemoJob(task, str(root), first_seed, mode, image_width, image_height, perturbation, provenance(),
                  action_noise_m, suite_version)
    return collect_episodes(job, episodes, workers, progress=progress, fmt=format_summary, repair=repair)


def collect_preset(preset: str, tasks=None, root: str | os.PathLike = DEFAULT_ROOT, workers: int = 2,
                   progress: bool = True, mode: str = "privileged", repair: bool = False,
                   action_noise_m: float = 0.0, suite_version: str = DEFAULT_SUITE_VERSION,
                   episodes: int | None = None) -> dict[str, dict]:
    """Collect the demonstrations of a COLLECT_PRESETS entry for `tasks` (default: every task);
    `episodes` per task instead of the preset's, where given (its image size and seeds stay)."""
    p = get_preset(COLLECT_PRESETS, preset)
    out = {}
    for task in (tasks or TASK_NAMES):
        out[task] = collect(task, p.demos_per_task if episodes is None else episodes, root, workers=workers, first_seed=p.first_seed, mode=mode,
                            image_width=p.image_width, image_height=p.image_height, progress=progress,
                            repair=repair, action_noise_m=action_noise_m, suite_version=suite_version)
        if out[task]["interrupted"]:
            break
    return out


def format_summary(s: dict) -> str:
    fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
    lines = [f"{s['task']}: {s['complete']}/{s['requested']} complete ({s['collected']} new, {s['skipped']} skipped), "
             f"{s['successes']} successes, failures: {fails}, wall {s['wall_s']:.1f} s"
             + (" [interrupted]" if s["interrupted"] else "")]
    return "\n".join(lines + summary_notes(s))
