"""The one resumable worker pool behind every collection (demonstrations and interventions).

Episode i of a task uses env seed `first_seed + i` and is stored as root/<task>/episode_<i>/.
Indices already complete in the store are skipped, so a killed collection is resumed by running
the same command again; complete episodes collected with other settings stop it (never mixed).
A damaged episode (EpisodeStore.verify: edited meta.json, a file failing its checks, a directory
without meta.json) is not complete: it is reported in the summary's `damaged` and left alone,
or with `repair` removed and collected again. Before any episode runs, the task directory must
take a file (`check_writable`): a root that is a file or read-only fails at once, not after
simulating every episode.
Workers are separate processes (spawn context), each with its own environment and renderer; the
parent renders nothing and imports no simulator. A worker writes each episode atomically, so
stopping the collection (Ctrl-C, SIGTERM, or SIGKILL of the parent, which takes its workers with
it) keeps every finished episode and leaves no half episode visible; temp directories of killed
writers are removed before and after.

A job (demos.DemoJob, interventions.InterventionJob) is a picklable description of one task's
collection that the pool hands to each worker:

    job.task, job.root, job.first_seed
    job.make_env()                 # in the worker, once
    job.run_episode(env, index)    # in the worker: collect and write one episode -> its record
    job.expected_meta(index)       # the meta.json fields a complete episode must agree with
    job.summary_extra(metas)       # job-specific summary fields over the complete episodes
"""

from __future__ import annotations

import collections
import ctypes
import errno
import multiprocessing as mp
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

from fawam.data.store import EpisodeCorruptError, EpisodeExistsError, EpisodeStore, episode_index, read_meta
from fawam.data.windows import episode_suite_version


class StoreNotWritableError(ValueError):
    """The store cannot take episodes: its root or task directory is a file, read-only or not permitted."""


# ---- worker side ---------------------------------------------------------------------------------

def die_with_parent(parent_pid: int) -> None:
    """A SIGKILLed collector (or evaluator) must not leave workers running behind it (Linux prctl)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _worker(job, parent_pid: int, threads: int, tasks, results) -> None:
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))   # before any torch import (checkpoint policies)
    try:
        env = job.make_env()
    except Exception:  # noqa: BLE001 - reported to the parent, which stops the collection
        results.put(("fatal", None, traceback.format_exc()))
        return
    while True:
        index = tasks.get()
        if index is None:
            break
        results.put(("start", index, os.getpid()))
        try:
            results.put(("done", index, job.run_episode(env, index)))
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


def _check_existing(store: EpisodeStore, job, done: set[int]) -> None:
    """Refuse to mix episodes collected with other settings under the same indices."""
    for i, m in _readable_metas(store, job.task, done).items():
        want = job.expected_meta(i)
        have = {k: m.get(k) for k in want}
        if "perturbation" in want:
            have["perturbation"] = (m.get("sim_config") or {}).get("perturbation")
        if "suite_version" in want:
            have["suite_version"] = episode_suite_version(m)
        if have != want:
            raise ValueError(f"{store.path(job.task, i)} was collected with {have}, this collection asks for {want}; "
                             f"use another root or matching settings")


def check_writable(root, task: str) -> None:
    """Raise StoreNotWritableError naming the path unless root/<task> is (or can be made) a
    directory that takes a file. Permission bits alone do not decide (root ignores them, a
    read-only mount does not show in them): a probe file is written there and removed."""
    task_dir = Path(root) / task
    for p in (task_dir, *task_dir.parents):      # the nearest part of the path that exists
        if p.exists():
            if not p.is_dir():
                raise StoreNotWritableError(f"cannot collect into {task_dir}: {p} is not a directory")
            break
    try:
        task_dir.mkdir(parents=True, exist_ok=True)
        if not os.access(task_dir, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, "not writable", str(task_dir))
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=task_dir)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise StoreNotWritableError(f"cannot collect into {e.filename or task_dir}: {e.strerror or e}") from e


def collect_episodes(job, episodes: int, workers: int, progress: bool = True, desc: str | None = None,
                     fmt=None, repair: bool = False) -> dict:
    """Collect episodes 0..episodes-1 of `job` under job.root, skipping complete ones; `repair`
    removes the damaged ones of that range and collects them again (`repaired`: those now
    intact). Returns (and with
    `progress`, prints with `fmt`) a summary: collected, skipped, complete, successes, failures
    by reason, errors, damaged (left in the store), repaired, wall time, interrupted, and the
    job's own fields."""
    if episodes < 0 or workers < 1 or job.first_seed < 0:
        raise ValueError(f"need episodes >= 0, workers >= 1, first_seed >= 0; got {episodes}, {workers}, "
                         f"{job.first_seed}")
    t_start = time.perf_counter()
    store = EpisodeStore(job.root)
    removed = store.clean_temp(job.task)
    damaged = {episode_index(p): p for p, _ in store.verify(job.task) if episode_index(p) < episodes}
    done = store.completed_indices(job.task) & set(range(episodes)) - set(damaged)
    _check_existing(store, job, done)
    todo = [i for i in range(episodes) if i not in done and (repair or i not in damaged)]
    if todo:
        check_writable(job.root, job.task)
    to_repair = [i for i in todo if i in damaged]
    for i in to_repair:
        shutil.rmtree(damaged[i])
    records: list[dict] = []
    errors: dict[int, str] = {}
    exists: list[int] = []
    interrupted = False
    if todo:
        interrupted = _run_workers(job, todo, min(workers, len(todo)), records, errors, exists, progress=progress,
                                   initial=len(done), total=episodes, desc=desc or job.task)
        store.clean_temp(job.task)  # what terminated workers left
    # Outcomes over every complete, intact episode of the requested range, old and new.
    bad = store.verify(job.task)
    intact = store.completed_indices(job.task) & set(range(episodes)) - {episode_index(p) for p, _ in bad}
    metas = list(_readable_metas(store, job.task, intact).values())
    fail = collections.Counter(m["failure_reason"] or "unknown" for m in metas if not m["success"])
    summary = {
        "task": job.task, "root": str(job.root), "requested": episodes, "collected": len(records),
        "skipped": len(done) + len(exists), "complete": len(metas), "missing": episodes - len(metas),
        "successes": sum(bool(m["success"]) for m in metas), "failures": dict(sorted(fail.items())),
        **job.summary_extra(metas),
        "errors": {str(k): v for k, v in sorted(errors.items())}, "damaged": [str(p) for p, _ in bad],
        "repaired": [str(damaged[i]) for i in to_repair if i in intact], "temp_dirs_removed": len(removed),
        "interrupted": interrupted, "wall_s": round(time.perf_counter() - t_start, 2),
        "sim_s_mean": round(sum(r["sim_s"] for r in records) / len(records), 3) if records else None,
        "write_s_mean": round(sum(r["write_s"] for r in records) / len(records), 3) if records else None,
    }
    if progress and fmt is not None:
        print(fmt(summary), flush=True)
    return summary


def summary_notes(s: dict) -> list[str]:
    """The lines every collection's summary adds under its counts: errors, repaired and damaged episodes."""
    lines = []
    if s["errors"]:
        lines.append(f"  errors in episodes {', '.join(s['errors'])} (not stored; rerun to retry)")
    if s["repaired"]:
        lines.append(f"  repaired (removed and collected again): {', '.join(s['repaired'])}")
    if s["damaged"]:
        lines.append(f"  damaged episodes, not counted as complete: {', '.join(s['damaged'])} "
                     f"(rerun with --repair to collect those below --episodes again)")
    return lines


def _run_workers(job, todo: list[int], n: int, records: list, errors: dict, exists: list, progress: bool,
                 initial: int, total: int, desc: str) -> bool:
    """Run `todo` on n spawned workers; True if interrupted (Ctrl-C / SIGTERM)."""
    from tqdm import tqdm

    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    for i in todo:
        tasks.put(i)
    for _ in range(n):
        tasks.put(None)
    threads = max(1, (os.cpu_count() or 1) // n)
    procs = [ctx.Process(target=_worker, args=(job, os.getpid(), threads, tasks, results), daemon=True,
                         name=f"collect-{job.task}-{k}") for k in range(n)]
    in_main = threading.current_thread() is threading.main_thread()
    old_term = signal.getsignal(signal.SIGTERM) if in_main else None

    def on_term(signum, frame):
        raise KeyboardInterrupt

    if in_main:
        signal.signal(signal.SIGTERM, on_term)
    bar = tqdm(total=total, initial=initial, desc=desc, unit="ep", disable=not progress, dynamic_ncols=True)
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
                print(f"\n[collect] {desc} episode {index} failed:\n{payload}", file=sys.stderr)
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
