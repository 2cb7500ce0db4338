"""`fawam eval`: the trials of every task, in parallel workers, resumable, and eval_info.json.

    fawam eval --policy runs/small/action/final --corrector runs/small/residual/final --out runs/eval
    fawam eval --policy scripted:privileged --trials 5 --workers 2 --out /tmp/eval_priv
    fawam eval --remote ws://127.0.0.1:8000 --trials 5 --out /tmp/eval_remote     # a `fawam serve`

Trial i of a task runs on env seed first_seed + i (EVAL_FIRST_SEED = 1,000,000 by default: disjoint from the
demonstrations' 0.. and the interventions' 500,000..). Each finished episode's record is written
atomically to OUT/episodes/<task>/<seed>.json, so a killed evaluation keeps every finished episode
and the same command resumes it; the first run writes OUT/config.json (the episode config:
policy and corrector with their checkpoint ids, conditions, runtime and safety configs), and a
run with another episode config is refused (use another OUT). More trials or other tasks may be
added to an OUT. Episodes run in `workers` spawned processes, each loading the policy once; with
one worker they run in this process. Videos (OUT/videos/<task>/<seed>.mp4) are drawn for the first
`videos` trials of each task when those episodes run (a finished episode is not rerun for one).

OUT/eval_info.json holds the command, the episode config and its id, the checkpoint ids, the
seeds, provenance (git commit), the success table (per task and overall, 95% Wilson intervals)
and every episode's record (fawam.eval.rollout.episode_record). It is a function of the records:
a rerun that runs nothing writes the same file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing as mp
import os
import signal
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from fawam.eval.config import (EvalCommand, PolicySource, config_id, episode_config, resolve_policy,
                               runtime_config, with_suite_version)
from fawam.files import to_jsonable, write_text_atomic

CONFIG_FILE = "config.json"
INFO_FILE = "eval_info.json"


def load_checkpoints(cmd: EvalCommand, source: PolicySource):
    """Load the policy and corrector checkpoints here, before any output, as `fawam serve` loads its
    policy: a missing, mismatched or damaged one is one error, not one in every episode. The
    policy stays loaded for the episodes of this process; the corrector (None without one) is
    returned for them."""
    from fawam.policies.load import existing_checkpoint, load_checkpoint

    if source.kind == "checkpoint":
        load_checkpoint(source.name)
    if cmd.corrector:
        from fawam.policies.residual_corrector import LearnedCorrector

        return LearnedCorrector.from_pretrained(existing_checkpoint(cmd.corrector, "corrector"))
    return None


def episode_path(out: Path, task: str, seed: int) -> Path:
    return out / "episodes" / task / f"{seed}.json"


def video_path(out: Path, task: str, seed: int) -> Path:
    return out / "videos" / task / f"{seed}.mp4"


# ---- the output directory ------------------------------------------------------------------------

def _differences(a, b, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [f"{prefix.rstrip('.')}: {a!r} here, {b!r} asked"]


def claim_out_dir(out: Path, config: dict) -> None:
    """Write OUT/config.json, or check that the one there is this episode config."""
    path = out / CONFIG_FILE
    if path.is_file():
        diff = _differences(json.loads(path.read_text()), to_jsonable(config))
        if diff:
            raise ValueError(f"{out} holds an evaluation with another config ({'; '.join(diff[:5])}); "
                             f"use another --out or the same settings")
        return
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(to_jsonable(config), indent=1, sort_keys=True))


def read_record(path: Path, cid: str) -> dict | None:
    """A finished episode's record of config `cid`, or None: not there, half-written by a crash of
    the file system, or made with another config (each is rerun, and its record replaced)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return record if record.get("config_id") == cid else None


# ---- workers -----------------------------------------------------------------------------------

class EpisodeRunner:
    """Runs and writes episodes of any task, building each task's env and policy once, with one
    policy source, one runtime config and one corrector (loaded here unless given) for all of them."""

    def __init__(self, cmd: EvalCommand, source: PolicySource, cid: str, commit: str | None, runtime,
                 corrector=None):
        from fawam.eval.rollout import load_corrector

        self.cmd, self.source, self.cid, self.commit, self.runtime = cmd, source, cid, commit, runtime
        self.corrector = corrector if corrector is not None else load_corrector(cmd)
        self.runners: dict = {}

    def run(self, task: str, trial: int) -> dict:
        from fawam.eval.rollout import TaskRunner

        seed = self.cmd.first_seed + trial
        draw = trial < self.cmd.videos
        key = (task, draw)
        if key not in self.runners:
            self.runners[key] = TaskRunner(task, self.cmd, render=draw, source=self.source, runtime=self.runtime,
                                           corrector=self.corrector)
        record, drawing = self.runners[key].run(seed, draw=draw)
        record.update(trial=trial, video=None, config_id=self.cid, git_commit=self.commit)
        out = self.cmd.out_dir
        if drawing is not None:
            from fawam.eval.video import write_rollout_video

            outcome = (f"SUCCESS in {record['time_to_success_s']:.2f} s" if record["success"]
                       else f"FAILED ({record['failure_reason']}) at {record['duration_s']:.2f} s")
            title = f"{task} seed {seed} [{self.cmd.policy or self.cmd.remote}]: {outcome}"
            path = write_rollout_video(video_path(out, task, seed), drawing, title=title)
            record["video"] = str(path.relative_to(out))
        path = episode_path(out, task, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(to_jsonable(record, nonfinite_as_null=True), indent=1))
        return record

    def close(self) -> None:
        for r in self.runners.values():
            r.close()
        self.runners = {}


_RUNNER: EpisodeRunner | None = None   # a worker process's runner


def _init_worker(cmd: EvalCommand, source: PolicySource, cid: str, commit: str | None, runtime,
                 threads: int, parent_pid: int) -> None:
    global _RUNNER
    from fawam.collect.pool import die_with_parent

    die_with_parent(parent_pid)                    # a killed evaluation leaves no episode running
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))   # before any torch import
    _RUNNER = EpisodeRunner(cmd, source, cid, commit, runtime)   # the worker loads its own corrector


def _run_in_worker(task: str, trial: int) -> dict:
    return _RUNNER.run(task, trial)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _run_all(cmd: EvalCommand, source: PolicySource, cid: str, commit: str | None, runtime, corrector,
             todo: list[tuple[str, int]], on_done) -> None:
    """Run every (task, trial) of `todo` with the policy of `source` under `runtime` (RuntimeConfig)
    with `corrector` (this process's; a worker process loads its own: the source is handed over
    as it is, never resolved again); `on_done(record)` for each as it finishes. Errors
    in episodes are collected and raised together once the others have run."""
    errors = {}
    n = min(cmd.workers, len(todo))
    if n <= 1:
        runner = EpisodeRunner(cmd, source, cid, commit, runtime, corrector)
        try:
            for key in todo:
                try:
                    on_done(runner.run(*key))
                except Exception as e:  # noqa: BLE001 - one bad episode must not stop the others
                    errors[key] = e
        finally:
            runner.close()
    else:
        threads = max(1, (os.cpu_count() or 1) // n)
        with contextlib.ExitStack() as stack:
            if threading.current_thread() is threading.main_thread():
                # SIGTERM as Ctrl-C: the running episodes finish and are kept
                stack.callback(signal.signal, signal.SIGTERM, signal.getsignal(signal.SIGTERM))
                signal.signal(signal.SIGTERM, _raise_interrupt)
            pool = stack.enter_context(ProcessPoolExecutor(
                n, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                initargs=(cmd, source, cid, commit, runtime, threads, os.getpid())))
            futures = {pool.submit(_run_in_worker, *key): key for key in todo}
            try:
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        if f.exception() is not None:
                            errors[futures[f]] = f.exception()
                        else:
                            on_done(f.result())
            except KeyboardInterrupt:
                pool.shutdown(wait=True, cancel_futures=True)   # running episodes finish and are kept
                raise
    if errors:
        listed = "; ".join(f"{t} trial {i}: {type(e).__name__}: {e}" for (t, i), e in sorted(errors.items()))
        raise RuntimeError(f"{len(errors)} episodes failed with an error (not recorded; rerun to retry): {listed}")


# ---- the evaluation ----------------------------------------------------------------------------

def run_eval(cmd: EvalCommand) -> dict:
    """Evaluate as `cmd` asks, skipping finished episodes; writes and returns eval_info.json."""
    from tqdm import tqdm

    from fawam.data.store import provenance
    from fawam.eval.stats import success_table

    cmd.validate()
    source = resolve_policy(cmd)          # the spec parsed, the configs or the server's metadata read: once
    corrector = load_checkpoints(cmd, source)
    cmd = with_suite_version(cmd, source)
    runtime = runtime_config(cmd, source)
    config = episode_config(cmd, source, runtime)
    cid = config_id(to_jsonable(config))
    out = cmd.out_dir
    claim_out_dir(out, config)
    prov = provenance()
    wanted = [(task, i) for task in cmd.task_list for i in range(cmd.trials)]
    records = {}
    for task, i in wanted:
        r = read_record(episode_path(out, task, cmd.first_seed + i), cid)
        if r is not None:
            records[task, i] = r
    todo = [key for key in wanted if key not in records]
    bar = tqdm(total=len(wanted), initial=len(records), desc="eval", unit="ep", disable=not cmd.progress,
               dynamic_ncols=True)

    def on_done(record: dict) -> None:
        records[record["task"], record["trial"]] = record
        bar.set_postfix(success=f"{sum(r['success'] for r in records.values())}/{len(records)}", refresh=False)
        bar.update(1)

    try:
        if todo:
            _run_all(cmd, source, cid, prov["git_commit"], runtime, corrector, todo, on_done)
    finally:
        bar.close()
    episodes = [records[key] for key in wanted]
    per_task, overall = success_table(episodes, cmd.task_list)
    info = {"command": dataclasses.asdict(cmd), "config": config, "config_id": cid,
            "checkpoint_ids": source.checkpoint_ids,
            "seeds": {"first": cmd.first_seed, "per_task": cmd.trials}, "provenance": prov,
            "tasks": per_task, "overall": overall, "episodes": episodes}
    info = to_jsonable(info, nonfinite_as_null=True)
    write_text_atomic(out / INFO_FILE, json.dumps(info, indent=1))
    return info
