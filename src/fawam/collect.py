"""Collect scripted-expert demonstrations into the episode store, in parallel and resumably.

Episode i of a task uses env seed `first_seed + i` and is stored as root/<task>/episode_<i>/.
Indices already complete in the store are skipped, so a killed collection is resumed by
running the same command again. Workers are separate processes (spawn context), each with its
own environment and renderer; the parent renders nothing. A worker writes each episode
atomically, so stopping the collection (Ctrl-C, SIGTERM, or SIGKILL of the parent, which takes
its workers with it) keeps every finished episode and leaves no half episode visible.
Failed expert episodes are kept (success=false); the training loader filters them.

    python -m fawam.collect --task erase_whiteboard --episodes 90 --root data/demos --workers 2
    python -m fawam.collect --preset small --root data/demos
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from fawam.data.recorder import Recorder
from fawam.data.store import (EpisodeCorruptError, EpisodeExistsError, EpisodeStore, provenance, read_meta,
                              write_episode)
from fawam.presets import COLLECT_PRESETS, get_preset
from fawam.sim import TASK_NAMES
from fawam.sim.experts import EXPERT_MODES
from fawam.sim.rollout import expert_seed  # imports no mujoco: the parent never does


@dataclass(frozen=True)
class CollectJob:
    """What every worker needs; picklable, sent once to each worker."""

    task: str
    root: str
    first_seed: int
    mode: str
    image_width: int
    image_height: int
    perturbation: bool
    provenance: dict


# ---- worker side ---------------------------------------------------------------------------------

def _die_with_parent(parent_pid: int) -> None:
    """A SIGKILLed collector must not leave workers writing episodes behind it (Linux prctl)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def collect_episode(env, job: CollectJob, index: int) -> dict:
    """Run the expert for episode `index` in `env` and write it; return its summary record."""
    from fawam.sim import make_expert
    from fawam.suite import CONTROL_HZ, WRENCH_HZ
    from fawam.sim.rollout import run_expert_episode
    import mujoco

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


def _worker(job: CollectJob, parent_pid: int, tasks, results) -> None:
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        from fawam.sim import make_env

        env = make_env(job.task, image_width=job.image_width, image_height=job.image_height,
                       perturbation=job.perturbation)
    except Exception:  # noqa: BLE001 - reported to the parent, which stops the collection
        results.put(("fatal", None, traceback.format_exc()))
        return
    while True:
        index = tasks.get()
        if index is None:
            break
        results.put(("start", index, os.getpid()))
        try:
            results.put(("done", index, collect_episode(env, job, index)))
        except EpisodeExistsError:
            results.put(("exists", index, None))
        except Exception:  # noqa: BLE001 - one bad episode must not stop the others
            results.put(("error", index, traceback.format_exc()))
    env.close()


# ---- parent side ---------------------------------------------------------------------------------

def _readable_metas(store: EpisodeStore, task: str, indices) -> dict[int, dict]:
    """meta.json of each complete episode in `indices` that can be read (damaged ones are reported apart)."""
    out = {}
    for i in sorted(indices):
        try:
            out[i] = read_meta(store.path(task, i))
        except EpisodeCorruptError:
            pass
    return out


def _check_existing(store: EpisodeStore, task: str, done: set[int], job: CollectJob) -> None:
    """Refuse to mix episodes collected with other settings under the same indices."""
    for i, m in _readable_metas(store, task, done).items():
        want = {"seed": job.first_seed + i, "expert_mode": job.mode, "perturbation": job.perturbation,
                "image_size": {"width": job.image_width, "height": job.image_height}}
        have = {k: m.get(k) for k in want}
        have["perturbation"] = (m.get("sim_config") or {}).get("perturbation")
        if have != want:
            raise ValueError(f"{store.path(task, i)} was collected with {have}, this collection asks for {want}; "
                             f"use another root or matching settings")


def collect(task: str, episodes: int, root: str | os.PathLike, workers: int = 2, first_seed: int = 0,
            mode: str = "privileged", image_width: int = 128, image_height: int = 96,
            perturbation: bool = False, progress: bool = True) -> dict:
    """Collect episodes 0..episodes-1 of `task` under `root`, skipping complete ones. Returns (and
    with `progress`, prints) a summary: collected, skipped, complete, successes, failures by
    reason, errors, wall time, interrupted."""
    from fawam.sim import TASKS
    from fawam.sim.experts import EXPERT_MODES

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if mode not in EXPERT_MODES:
        raise ValueError(f"unknown expert mode {mode!r}; valid: {EXPERT_MODES}")
    if episodes < 0 or workers < 1 or first_seed < 0:
        raise ValueError(f"need episodes >= 0, workers >= 1, first_seed >= 0; got {episodes}, {workers}, {first_seed}")
    t_start = time.perf_counter()
    store = EpisodeStore(root)
    removed = store.clean_temp(task)
    done = store.completed_indices(task) & set(range(episodes))
    job = CollectJob(task, str(root), first_seed, mode, image_width, image_height, perturbation, provenance())
    _check_existing(store, task, done, job)
    todo = [i for i in range(episodes) if i not in done]
    records: list[dict] = []
    errors: dict[int, str] = {}
    exists: list[int] = []
    interrupted = False
    if todo:
        interrupted = _run_workers(job, todo, min(workers, len(todo)), records, errors, exists,
                                   progress=progress, initial=len(done), total=episodes)
        store.clean_temp(task)  # what terminated workers left
    # Outcomes over every complete episode of the requested range, old and new.
    outcomes = list(_readable_metas(store, task, store.completed_indices(task) & set(range(episodes))).values())
    fail = collections.Counter(m["failure_reason"] or "unknown" for m in outcomes if not m["success"])
    summary = {
        "task": task, "root": str(root), "requested": episodes, "collected": len(records),
        "skipped": len(done) + len(exists), "complete": len(outcomes), "missing": episodes - len(outcomes),
        "successes": sum(bool(m["success"]) for m in outcomes), "failures": dict(sorted(fail.items())),
        "errors": {str(k): v for k, v in sorted(errors.items())}, "temp_dirs_removed": len(removed),
        "interrupted": interrupted, "wall_s": round(time.perf_counter() - t_start, 2),
        "sim_s_mean": round(sum(r["sim_s"] for r in records) / len(records), 3) if records else None,
        "write_s_mean": round(sum(r["write_s"] for r in records) / len(records), 3) if records else None,
    }
    bad = store.verify(task)
    if bad:
        summary["damaged"] = [str(p) for p, _ in bad]
    if progress:
        print(format_summary(summary), flush=True)
    return summary


def _run_workers(job: CollectJob, todo: list[int], n: int, records: list, errors: dict, exists: list,
                 progress: bool, initial: int, total: int) -> bool:
    """Run `todo` on n spawned workers; True if interrupted (Ctrl-C / SIGTERM)."""
    from tqdm import tqdm

    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    for i in todo:
        tasks.put(i)
    for _ in range(n):
        tasks.put(None)
    procs = [ctx.Process(target=_worker, args=(job, os.getpid(), tasks, results), daemon=True,
                         name=f"collect-{job.task}-{k}") for k in range(n)]
    in_main = __import__("threading").current_thread() is __import__("threading").main_thread()
    old_term = signal.getsignal(signal.SIGTERM) if in_main else None

    def on_term(signum, frame):
        raise KeyboardInterrupt

    if in_main:
        signal.signal(signal.SIGTERM, on_term)
    bar = tqdm(total=total, initial=initial, desc=job.task, unit="ep", disable=not progress, dynamic_ncols=True)
    running: dict[int, int] = {}  # index -> worker pid
    finished = 0
    interrupted = False
    try:
        for p in procs:
            p.start()
        while finished < len(todo):
            try:
                kind, index, payload = results.get(timeout=1.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs):
                    # All workers gone with work left (crashed): report what never finished.
                    for i in todo:
                        if i not in {r["index"] for r in records} and i not in errors and i not in exists:
                            errors[i] = "worker process died" + (" while running it" if i in running else "")
                    break
                continue
            if kind == "fatal":
                raise RuntimeError(f"collection worker could not start:\n{payload}")
            if kind == "start":
                running[index] = payload
                continue
            running.pop(index, None)
            finished += 1
            if kind == "done":
                records.append(payload)
            elif kind == "exists":
                exists.append(index)
            else:
                errors[index] = payload
                print(f"\n[collect] {job.task} episode {index} failed:\n{payload}", file=sys.stderr)
            ok = sum(r["success"] for r in records)
            bar.set_postfix(success=f"{ok}/{len(records)}", errors=len(errors), refresh=False)
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if interrupted:
            for p in procs:
                if p.is_alive():
                    p.terminate()
        for p in procs:
            # Finished workers exit on their sentinel; terminating them mid-exit leaks semaphores.
            p.join(timeout=10 if interrupted else 60)
            if p.is_alive():
                p.kill()
                p.join()
        for q in (tasks, results):
            q.cancel_join_thread()
            q.close()
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
    return interrupted


def collect_preset(preset: str, tasks=None, root: str | os.PathLike = "data/demos", workers: int = 2,
                   progress: bool = True, mode: str = "privileged") -> dict[str, dict]:
    """Collect the demonstrations of a COLLECT_PRESETS entry for `tasks` (default: every task)."""
    from fawam.sim import TASK_NAMES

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
    """The options of `collect`; shared with the `fawam collect` CLI."""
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
    return report_summaries(summaries, args)


def report_summaries(summaries: dict, args: argparse.Namespace, fmt=None) -> int:
    """Print (if the progress bar did not) and save the per-task summaries; the exit status:
    130 when interrupted, 1 when an episode failed with an error, else 0."""
    if args.no_progress:  # with progress on, collect() printed each summary already
        for s in summaries.values():
            print((fmt or format_summary)(s))
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=1))
    if any(s["interrupted"] for s in summaries.values()):
        return 130
    return 1 if any(s["errors"] for s in summaries.values()) else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fawam.collect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
