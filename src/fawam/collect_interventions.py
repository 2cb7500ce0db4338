"""Intervention data: a chunk policy runs with the simulated operator in the loop (SPEC 2-3; paper
Sec. 3.3 "Correction Dataset Collection"), recorded into the episode store, resumably.

    fawam collect --interventions --policy scripted:noisy --task peel_cucumber --episodes 20
    fawam collect --interventions --policy runs/small/action/final --preset small
    python -m fawam.collect_interventions --policy scripted:noisy --task wipe_vase --episodes 20

The policy executes its chunks open loop at 30 Hz, one chunk per second (T = 30 steps); the
operator (fawam.sim.operator) watches the true contact and corrects the commands. The policy is
a FawamPolicy checkpoint directory, or `scripted:<mode>` (fawam.policies.scripted: the task's
scripted expert run open loop from a noisy geometry estimate; `scripted:noisy` by default).
Episode i of a task uses env seed first_seed + i (default first seed 500000, far from the
demonstrations' 0.. and the evaluation's 1000000..; `--first-seed 0`, fawam collect's default,
means that default) and goes to root/<task>/episode_<i>/ (default root data/interventions, never
the demonstrations' store); complete episodes are skipped, so a killed collection resumes when
the same command runs again. `--preset` sets 20 episodes per task (tiny: 2), as the paper's 20.

An intervention episode is a demonstration episode (fawam.data.store) with, per 30 Hz frame,

    frames/action            the command applied (corrected, clipped to the workspace)
    frames/base_action       the policy's command                                    [T, 6]
    frames/corrected_action  the operator's command (= base_action where gate = 0)   [T, 6]
    frames/residual          corrected_action - base_action: the residual target     [T, 6]
    frames/gate              1 inside interventions, 0 elsewhere                     [T] uint8
    frames/operator_phase    0 idle, 1 waiting (reaction delay), 2 holding, 3 easing [T] uint8
    frames/base_wrench       the policy's predicted wrench for that step (0 if none) [T, 6]
    frames/chunk_step        index of the step within its chunk                      [T] int16

and a 1 Hz group `chunks` (t_s, start_frame [C], actions [C, T, 6], wrenches [C, T, 6]) holding
every chunk as predicted, so a training sample sees exactly what the corrector sees at runtime
(the upcoming base actions of the current chunk only). meta.json adds kind = "intervention",
the policy spec, the operator's config, seed and its interventions (onset, reaction, kind, end).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fawam.data.recorder import Recorder
from fawam.data.store import (EpisodeCorruptError, EpisodeExistsError, EpisodeStore, provenance, read_meta,
                              write_episode)

INTERVENTION_FIRST_SEED = 500_000
INTERVENTION_EPISODES = {"tiny": 2, "small": 20, "paper": 20}   # per task (paper: 20)
DEFAULT_ROOT = "data/interventions"


# ---- the chunk loop ----------------------------------------------------------------------------------

def run_chunk_episode(env, policy, seed: int, operator=None, corrector=None, tau: float = 0.8,
                      corrector_every: int = 3, on_step=None, options: dict | None = None) -> dict:
    """One episode of a chunk policy at 30 Hz, with the operator or a corrector (or neither) in the loop.

    The policy is asked for a chunk whenever the previous one is used up; its T actions run open
    loop. With `operator` (fawam.sim.operator.InterventionOperator) each command goes through
    operator.correct; with `corrector` (fawam.models.residual.Corrector) the corrector runs every
    `corrector_every` steps (3 = 10 Hz) and, when its gate exceeds `tau`, adds its residual to the
    next steps of the current chunk (a stand-in for fawam.runtime until it exists: no latency, no
    safety layer). `on_step(obs, action, info, **streams)` sees every step (a store Recorder).
    Returns the last info, with "chunks" (the predicted chunks) and "corrector_calls"."""
    if operator is not None and corrector is not None:
        raise ValueError("run either the operator (data collection) or a corrector (evaluation), not both")
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    if operator is not None:
        operator.reset(info)
    feed = None
    if corrector is not None:
        from fawam.models.residual import CorrectorFeed

        feed = CorrectorFeed(corrector.config)
    if on_step is not None:
        on_step(None, None, info)
    chunks = {"t_s": [], "start_frame": [], "actions": [], "wrenches": []}
    actions = wrenches = None
    k = i = 0
    residual, gate_on, call_k = None, False, 0
    calls = []
    while True:
        if actions is None or i >= len(actions):
            actions, wrenches = policy.predict_chunk(obs)
            actions = np.asarray(actions, dtype=np.float64)
            if actions.ndim != 2 or actions.shape[1] != 6 or not np.all(np.isfinite(actions)):
                raise ValueError(f"policy returned a chunk of shape {actions.shape} (or non-finite); expected [T, 6]")
            has_w = wrenches is not None
            wrenches = np.asarray(wrenches, dtype=np.float64) if has_w else np.zeros_like(actions)
            chunks["t_s"].append(float(info["t_s"]))
            chunks["start_frame"].append(k)
            chunks["actions"].append(actions.copy())
            chunks["wrenches"].append(wrenches.copy())
            i = 0
            if feed is not None:
                feed.new_chunk(actions, wrenches if has_w else None)
                residual = None
        base = actions[i]
        gate, phase = 0, 0
        if operator is not None:
            command, gate = operator.correct(base)
            phase = operator.phase
        elif feed is not None:
            if i % corrector_every == 0 or residual is None:
                r, g = corrector.step(obs["wrench"], obs["proprio"], **feed.inputs())
                residual, gate_on, call_k = r, g > tau, k
                calls.append({"t_s": float(info["t_s"]), "gate": g, "residual_norm": float(np.linalg.norm(r[0, :3]))})
            j = k - call_k
            command = base + residual[j] if gate_on and j < len(residual) else base.copy()
            gate = int(gate_on)
        else:
            command = base.copy()
        obs_next, _, terminated, truncated, info = env.step(command)
        if operator is not None:
            operator.observe(info)
        if feed is not None:
            feed.step_done(info["wrench_filtered"][-1])
        if on_step is not None:
            on_step(obs, command, info, base_action=base.copy(), corrected_action=command,
                    residual=command - base, gate=np.uint8(gate), operator_phase=np.uint8(phase),
                    base_wrench=wrenches[i].copy(), chunk_step=np.int16(i))
        obs = obs_next
        k += 1
        i += 1
        if terminated or truncated:
            out = dict(info)
            out["chunks"] = {key: np.asarray(v) for key, v in chunks.items()}
            out["chunks"]["has_wrench"] = has_w
            out["corrector_calls"] = calls
            return out


# ---- one episode into the store -----------------------------------------------------------------------

def chunk_episode(recorder, info: dict, meta: dict | None = None) -> dict:
    """The episode dict of a run_chunk_episode rollout recorded by `recorder`: its frames and
    wrench, the 1 Hz `chunks` group and the intervention fields of meta.json."""
    episode = recorder.episode()
    ch = info["chunks"]
    episode["rates_hz"]["chunks"] = 1.0
    episode["streams"]["chunks"] = {"t_s": ch["t_s"], "start_frame": ch["start_frame"].astype(np.int64),
                                    "actions": ch["actions"], "wrenches": ch["wrenches"]}
    gate = episode["streams"]["frames"]["gate"]
    episode["meta"].update({"kind": "intervention", "predicted_wrench": bool(ch["has_wrench"]),
                            "chunk_len": int(ch["actions"].shape[1]), "intervention_frames": int(gate.sum()),
                            "intervention_fraction": float(gate.mean()), **(meta or {})})
    return episode


@dataclass(frozen=True)
class InterventionJob:
    task: str
    root: str
    policy: str                # "scripted:<mode>" or a checkpoint directory
    first_seed: int
    perturbation: bool
    images: bool
    image_width: int
    image_height: int
    provenance: dict


def make_policy(spec: str, env, seed: int, _cache: dict = {}):  # noqa: B006 - one checkpoint per process
    """The chunk policy for `spec` and episode `seed`."""
    from fawam.policies.scripted import ScriptedChunkPolicy, parse_policy_spec
    from fawam.sim.rollout import expert_seed

    kind, arg = parse_policy_spec(spec)
    if kind == "scripted":
        return ScriptedChunkPolicy(env, mode=arg, seed=expert_seed(seed))
    if arg not in _cache:
        from fawam.policies.fawam_policy import FawamPolicy

        _cache[arg] = FawamPolicy.from_pretrained(arg)
    policy = _cache[arg]
    policy.seed = int(seed)
    return policy


def policy_image_size(spec: str) -> tuple[int, int] | None:
    """(width, height) a checkpoint policy reads, None for a scripted one."""
    from fawam.policies.scripted import parse_policy_spec

    kind, arg = parse_policy_spec(spec)
    if kind == "scripted":
        return None
    from fawam.policies.checkpoint import read_config

    h, w = read_config(arg)["model"]["image_hw"]
    return int(w), int(h)


def make_intervention_env(job: InterventionJob):
    from fawam.sim import make_env

    return make_env(job.task, render=job.images, image_width=job.image_width, image_height=job.image_height,
                    perturbation=job.perturbation)


def collect_intervention_episode(env, job: InterventionJob, index: int) -> dict:
    """Run episode `index` with the operator and write it; return its summary record."""
    import mujoco

    from fawam.sim.operator import InterventionOperator, OperatorConfig, operator_seed
    from fawam.suite import CONTROL_HZ, WRENCH_HZ

    seed = job.first_seed + index
    t0 = time.perf_counter()
    policy = make_policy(job.policy, env, seed)
    op_cfg = OperatorConfig()
    operator = InterventionOperator(env, op_cfg, seed=operator_seed(seed))
    meta = {"task": job.task, "kind": "intervention", "policy": job.policy,
            "provenance": {**job.provenance, "mujoco_version": mujoco.__version__},
            "operator": {"config": op_cfg.to_dict(), "seed": operator_seed(seed)}}
    rec = Recorder(env, seed=seed, index=index, meta=meta, wrench_hz=WRENCH_HZ, frame_hz=CONTROL_HZ)
    info = run_chunk_episode(env, policy, seed, operator=operator, on_step=rec)
    t_sim = time.perf_counter() - t0
    summary = operator.summary()
    episode = chunk_episode(rec, info, {"operator": {**meta["operator"], **summary}})
    path = write_episode(job.root, episode)
    m = episode["meta"]
    return {"index": index, "seed": seed, "success": m["success"], "failure_reason": m["failure_reason"],
            "duration_s": m["duration_s"], "interventions": summary["interventions"],
            "intervention_fraction": m["intervention_fraction"], "sim_s": t_sim,
            "write_s": time.perf_counter() - t0 - t_sim, "path": str(path)}


# ---- the collection --------------------------------------------------------------------------------

_WORKER: dict = {}


def _worker_init(job: InterventionJob, threads: int) -> None:
    import signal

    from fawam.collect import _die_with_parent

    _die_with_parent(os.getppid())
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C is the parent's to handle
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass
    _WORKER["job"], _WORKER["env"] = job, make_intervention_env(job)


def _worker_run(index: int) -> tuple[str, int, object]:
    import traceback

    try:
        return "done", index, collect_intervention_episode(_WORKER["env"], _WORKER["job"], index)
    except EpisodeExistsError:
        return "exists", index, None
    except Exception:  # noqa: BLE001 - one bad episode must not stop the others
        return "error", index, traceback.format_exc()


def _check_existing(store: EpisodeStore, task: str, done: set[int], job: InterventionJob) -> None:
    """Refuse to mix episodes collected with other settings (or demonstrations) under the same indices."""
    for i in sorted(done):
        try:
            m = read_meta(store.path(task, i))
        except EpisodeCorruptError:
            continue
        want = {"kind": "intervention", "seed": job.first_seed + i, "policy": job.policy,
                "perturbation": job.perturbation}
        have = {"kind": m.get("kind"), "seed": m.get("seed"), "policy": m.get("policy"),
                "perturbation": (m.get("sim_config") or {}).get("perturbation")}
        if have != want:
            raise ValueError(f"{store.path(task, i)} was collected with {have}, this collection asks for {want}; "
                             "use another root or matching settings")


def collect_interventions(task: str, episodes: int, root: str | os.PathLike = DEFAULT_ROOT,
                          policy: str = "scripted:noisy", workers: int = 1, first_seed: int = INTERVENTION_FIRST_SEED,
                          perturbation: bool = False, images: bool | None = None, image_width: int = 128,
                          image_height: int = 96, progress: bool = True) -> dict:
    """Collect intervention episodes 0..episodes-1 of `task` under `root`, skipping complete ones.
    `images` defaults to what the policy needs (a checkpoint reads them, a scripted policy not)."""
    from fawam.policies.scripted import parse_policy_spec
    from fawam.sim import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if episodes < 0 or workers < 1 or first_seed < 0:
        raise ValueError(f"need episodes >= 0, workers >= 1, first_seed >= 0; got {episodes}, {workers}, {first_seed}")
    kind, arg = parse_policy_spec(policy)
    if kind == "checkpoint":
        if not Path(arg).is_dir():
            raise FileNotFoundError(f"policy checkpoint {arg} does not exist (or give scripted:<mode>)")
        image_width, image_height = policy_image_size(policy)
        if images is False:
            raise ValueError("a checkpoint policy reads images: collection with it renders them")
        images = True
    images = bool(images)
    t_start = time.perf_counter()
    store = EpisodeStore(root)
    removed = store.clean_temp(task)
    done = store.completed_indices(task) & set(range(episodes))
    job = InterventionJob(task, str(root), policy, first_seed, perturbation, images, image_width, image_height,
                          provenance())
    _check_existing(store, task, done, job)
    todo = [i for i in range(episodes) if i not in done]
    records, errors, exists = [], {}, []
    interrupted = False
    try:
        from tqdm import tqdm

        bar = tqdm(total=episodes, initial=len(done), desc=f"{task} interventions", unit="ep",
                   disable=not progress or not todo, dynamic_ncols=True)
        for kind_, index, payload in _run(job, todo, workers):
            if kind_ == "done":
                records.append(payload)
            elif kind_ == "exists":
                exists.append(index)
            else:
                errors[index] = payload
                print(f"\n[collect --interventions] {task} episode {index} failed:\n{payload}", file=sys.stderr)
            bar.set_postfix(success=f"{sum(r['success'] for r in records)}/{len(records)}", refresh=False)
            bar.update(1)
        bar.close()
    except KeyboardInterrupt:
        interrupted = True
    store.clean_temp(task)
    metas = []
    for i in sorted(store.completed_indices(task) & set(range(episodes))):
        try:
            metas.append(read_meta(store.path(task, i)))
        except EpisodeCorruptError:
            pass
    fail = collections.Counter(m["failure_reason"] or "unknown" for m in metas if not m["success"])
    summary = {
        "task": task, "root": str(root), "policy": policy, "requested": episodes, "collected": len(records),
        "skipped": len(done) + len(exists), "complete": len(metas), "missing": episodes - len(metas),
        "successes": sum(bool(m["success"]) for m in metas), "failures": dict(sorted(fail.items())),
        "with_interventions": sum(m.get("operator", {}).get("interventions", 0) > 0 for m in metas),
        "intervention_frames": sum(int(m.get("intervention_frames", 0)) for m in metas),
        "frames": sum(int(m.get("num_frames", 0)) for m in metas),
        "errors": {str(k): v for k, v in sorted(errors.items())}, "temp_dirs_removed": len(removed),
        "interrupted": interrupted, "wall_s": round(time.perf_counter() - t_start, 2),
    }
    if progress:
        print(format_summary(summary), flush=True)
    return summary


def _run(job: InterventionJob, todo: list[int], workers: int):
    """Yield (kind, index, payload) per episode: in this process for one worker, else spawned workers."""
    if not todo:
        return
    if workers == 1:
        env = make_intervention_env(job)
        try:
            for index in todo:
                try:
                    yield "done", index, collect_intervention_episode(env, job, index)
                except EpisodeExistsError:
                    yield "exists", index, None
        finally:
            env.close()
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    n = min(workers, len(todo))
    threads = max(1, (os.cpu_count() or 1) // n)
    with ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                             initargs=(job, threads)) as pool:
        futures = [pool.submit(_worker_run, i) for i in todo]
        try:
            for f in as_completed(futures):
                yield f.result()
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            for p in list(getattr(pool, "_processes", {}).values()):   # finished episodes are already on disk
                p.terminate()
            raise


def format_summary(s: dict) -> str:
    fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
    frac = s["intervention_frames"] / s["frames"] if s["frames"] else 0.0
    lines = [f"{s['task']} [{s['policy']}]: {s['complete']}/{s['requested']} complete ({s['collected']} new, "
             f"{s['skipped']} skipped), {s['successes']} successes, failures: {fails}, "
             f"{s['with_interventions']} with interventions, {frac:.0%} of frames corrected, wall {s['wall_s']:.1f} s"
             + (" [interrupted]" if s["interrupted"] else "")]
    if s["errors"]:
        lines.append(f"  errors in episodes {', '.join(s['errors'])} (not stored; rerun to retry)")
    return "\n".join(lines)


# ---- command line --------------------------------------------------------------------------------

def add_arguments(p: argparse.ArgumentParser, standalone: bool = False) -> None:
    """Options of intervention collection. Wired into `fawam collect` (whose parser already has
    --task, --preset, --episodes, --first-seed, --workers, --image-width/height, --perturbation,
    --no-progress, --json from fawam.collect.add_arguments) only the extras are added; `standalone`
    adds those shared ones too."""
    if standalone:
        from fawam.collect import add_arguments as add_collect_arguments

        add_collect_arguments(p)
    g = p.add_argument_group("interventions (fawam collect --interventions)")
    g.add_argument("--interventions", action="store_true", default=standalone,
                   help="collect intervention episodes: the policy runs, the simulated operator corrects it")
    g.add_argument("--policy", default="scripted:noisy",
                   help="chunk policy: a FawamPolicy checkpoint directory or scripted:<mode> (default scripted:noisy)")
    g.add_argument("--intervention-root", default=DEFAULT_ROOT,
                   help=f"episode store of intervention episodes (default {DEFAULT_ROOT}; never the demonstrations')")
    g.add_argument("--images", action="store_true", help="render and store camera images with a scripted policy")


def run_from_args(args: argparse.Namespace) -> int:
    from fawam.presets import get_preset
    from fawam.sim import TASK_NAMES

    first_seed = args.first_seed if args.first_seed else INTERVENTION_FIRST_SEED
    if args.preset:
        episodes = get_preset(INTERVENTION_EPISODES, args.preset)
        tasks = args.tasks or list(TASK_NAMES)
    else:
        if not args.tasks or args.episodes is None:
            raise SystemExit("collect --interventions: give --preset, or --task and --episodes")
        episodes, tasks = args.episodes, args.tasks
    summaries = {}
    for task in tasks:
        summaries[task] = collect_interventions(task, episodes, args.intervention_root, policy=args.policy,
                                                workers=args.workers, first_seed=first_seed,
                                                perturbation=args.perturbation, images=args.images or None,
                                                image_width=args.image_width, image_height=args.image_height,
                                                progress=not args.no_progress)
        if summaries[task]["interrupted"]:
            break
    from fawam.collect import report_summaries

    return report_summaries(summaries, args, fmt=format_summary)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fawam.collect_interventions", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p, standalone=True)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
