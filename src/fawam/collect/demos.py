"""Scripted-expert demonstrations into the episode store, in parallel and resumably (fawam.collect.pool).

    fawam collect --task erase_whiteboard --episodes 90 --root data/demos --workers 2
    fawam collect --preset small --root data/demos

The expert acts once per 30 Hz step (fawam.sim.rollout.run_expert_episode: the demonstrator,
not a chunk policy). Failed expert episodes are kept (success=false); the training loader
filters them.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

from fawam.collect.pool import collect_episodes, report_summaries
from fawam.presets import COLLECT_PRESETS, get_preset
from fawam.sim import TASK_NAMES
from fawam.sim.experts import EXPERT_MODES
from fawam.sim.rollout import expert_seed  # imports no mujoco: the parent never does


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

    def make_env(self):
        from fawam.sim import make_env

        return make_env(self.task, image_width=self.image_width, image_height=self.image_height,
                        perturbation=self.perturbation)

    def run_episode(self, env, index: int) -> dict:
        return collect_demo_episode(env, self, index)

    def expected_meta(self, index: int) -> dict:
        return {"seed": self.first_seed + index, "expert_mode": self.mode, "perturbation": self.perturbation,
                "image_size": {"width": self.image_width, "height": self.image_height}}

    def summary_extra(self, metas: list[dict]) -> dict:
        return {}


def collect_demo_episode(env, job: DemoJob, index: int) -> dict:
    """Run the expert for episode `index` in `env` and write it; return its summary record."""
    import mujoco

    from fawam.data.recorder import Recorder
    from fawam.data.store import write_episode
    from fawam.sim import make_expert
    from fawam.suite import CONTROL_HZ, WRENCH_HZ
    from fawam.sim.rollout import run_expert_episode

    seed = job.first_seed + index
    t0 = time.perf_counter()
    expert = make_expert(job.task, env, mode=job.mode, seed=expert_seed(seed))
    meta = {"task": job.task, "provenance": {**job.provenance, "mujoco_version": mujoco.__version__},
            "expert_seed": expert_seed(seed)}
    rec = Recorder(env, seed=seed, mode=job.mode, index=index, meta=meta, wrench_hz=WRENCH_HZ, frame_hz=CONTROL_HZ)
    run_expert_episode(env, expert, seed, on_step=rec)
    t_sim = time.perf_counter() - t0
    episode = rec.episode()
    path = write_episode(job.root, episode)
    m = episode["meta"]
    return {"index": index, "seed": seed, "success": m["success"], "failure_reason": m["failure_reason"],
            "duration_s": m["duration_s"], "sim_s": t_sim, "write_s": time.perf_counter() - t0 - t_sim,
            "path": str(path)}


def collect(task: str, episodes: int, root: str | os.PathLike, workers: int = 2, first_seed: int = 0,
            mode: str = "privileged", image_width: int = 128, image_height: int = 96,
            perturbation: bool = False, progress: bool = True) -> dict:
    """Collect demonstrations 0..episodes-1 of `task` under `root`, skipping complete ones."""
    from fawam.data.store import provenance
    from fawam.sim import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if mode not in EXPERT_MODES:
        raise ValueError(f"unknown expert mode {mode!r}; valid: {EXPERT_MODES}")
    job = DemoJob(task, str(root), first_seed, mode, image_width, image_height, perturbation, provenance())
    return collect_episodes(job, episodes, workers, progress=progress, fmt=format_summary)


def collect_preset(preset: str, tasks=None, root: str | os.PathLike = "data/demos", workers: int = 2,
                   progress: bool = True, mode: str = "privileged") -> dict[str, dict]:
    """Collect the demonstrations of a COLLECT_PRESETS entry for `tasks` (default: every task)."""
    p = get_preset(COLLECT_PRESETS, preset)
    out = {}
    for task in (tasks or TASK_NAMES):
        out[task] = collect(task, p.demos_per_task, root, workers=workers, first_seed=p.first_seed, mode=mode,
                            image_width=p.image_width, image_height=p.image_height, progress=progress)
        if out[task]["interrupted"]:
            break
    return out


def format_summary(s: dict) -> str:
    fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
    lines = [f"{s['task']}: {s['complete']}/{s['requested']} complete ({s['collected']} new, {s['skipped']} skipped), "
             f"{s['successes']} successes, failures: {fails}, wall {s['wall_s']:.1f} s"
             + (" [interrupted]" if s["interrupted"] else "")]
    if s["errors"]:
        lines.append(f"  errors in episodes {', '.join(s['errors'])} (not stored; rerun to retry)")
    if s.get("damaged"):
        lines.append(f"  damaged episodes (delete them and rerun): {', '.join(s['damaged'])}")
    return "\n".join(lines)


# ---- command line --------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `fawam collect`."""
    p.add_argument("--root", "--out", dest="root", default="data/demos", help="episode store root directory")
    p.add_argument("--task", action="append", dest="tasks", choices=list(TASK_NAMES),
                   help="task name (repeatable; default with --preset: all)")
    p.add_argument("--preset", choices=list(COLLECT_PRESETS), help="episodes and image size from COLLECT_PRESETS")
    p.add_argument("--episodes", type=int, help="episodes per task (with --task)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--mode", default="privileged", choices=EXPERT_MODES, help="scripted expert mode")
    p.add_argument("--image-width", type=int, default=128)
    p.add_argument("--image-height", type=int, default=96)
    p.add_argument("--perturbation", action="store_true", help="apply the task's mid-episode perturbation")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", help="write the summary here")


def run_from_args(args: argparse.Namespace) -> int:
    if args.preset:
        summaries = collect_preset(args.preset, args.tasks, args.root, workers=args.workers,
                                   progress=not args.no_progress, mode=args.mode)
    else:
        if not args.tasks or args.episodes is None:
            raise SystemExit("collect: give --preset, or --task and --episodes")
        summaries = {}
        for task in args.tasks:
            summaries[task] = collect(task, args.episodes, args.root, workers=args.workers,
                                      first_seed=args.first_seed, mode=args.mode, image_width=args.image_width,
                                      image_height=args.image_height, perturbation=args.perturbation,
                                      progress=not args.no_progress)
            if summaries[task]["interrupted"]:
                break
    return report_summaries(summaries, args, fmt=format_summary)
