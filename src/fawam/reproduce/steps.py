"""Running one step of the plan with the command that owns it, and telling whether it is finished.

    done(step, ctx)        its artifact is complete and is the one this run asks for
    execute(step, ctx)     run it (each underlying command resumes what a killed run left)

A step is finished when its artifact is, never because a ledger says so: the demonstrations and
interventions when every requested episode is complete in the store with this run's expert mode
or policy; a training run when runs/<name>/final holds the preset's steps x batch (stage 3: its
epochs) on this run's data and tasks; an evaluation when its eval_info.json has this run's
episode config id (policy and corrector module ids, conditions, runtime) and covers the
requested tasks x trials. Stages 0-2 and the VLAs train in this process, or with
`train_processes` > 1 under `accelerate launch` (gloo DDP on CPUs, as benchmarks/train_small.sh).
In this process, stage 2's pending variants (FAWAM, obs_only, GE-Act) train together in lockstep
(`lockstep_partners`, `train_together`): one forward of the frozen video model per step serves
all three, and each run's weights are bit for bit the ones it gets alone (tests/test_train.py;
`benchmarks/bench_train.py --together` measures the saving).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from fawam.presets import (COLLECT_PRESETS, EVAL_FIRST_SEED, INTERVENTION_EPISODES, INTERVENTION_PERTURBED_EPISODES,
                           get_preset)
from fawam.reproduce.plan import Step, budget, interventions_root, paths, seed_root
from fawam.sim import expert_plan
from fawam.train.table import stage_entry

TRACE_FILE = "trace.json"
TRACE_ARRAYS = "trace.npz"


@dataclass
class Context:
    cmd: object                        # the ReproduceCommand
    tasks: tuple

    @property
    def paths(self) -> dict[str, Path]:
        return paths(self.cmd.out_dir, self.cmd.mode)

    def runs(self, seed: int = 0) -> Path:
        return seed_root(self.cmd.out_dir, seed) / "runs"

    def final(self, run: str, seed: int = 0) -> Path:
        return self.runs(seed) / run / "final"


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# ---- episode stores --------------------------------------------------------------------------------

def _store_complete(root: Path, tasks, episodes: int, key: str, value, **more) -> bool:
    """Every task holds episodes 0..episodes-1, complete, each with meta[key] == value (and each
    of `more`'s keys with its value)."""
    from fawam.data.store import EpisodeCorruptError, EpisodeStore, read_meta

    store = EpisodeStore(root)
    for task in tasks:
        if not set(range(episodes)) <= store.completed_indices(task):
            return False
        for i in range(episodes):
            try:
                m = read_meta(store.path(task, i))
                if any(m.get(k) != v for k, v in {key: value, **more}.items()):
                    return False
            except EpisodeCorruptError:
                return False
    return True


def _check_collected(summaries: dict) -> dict:
    if any(s["interrupted"] for s in summaries.values()):
        raise KeyboardInterrupt
    bad = {t: s for t, s in summaries.items() if s["missing"] or s["errors"] or s["damaged"]}
    if bad:
        raise RuntimeError("; ".join(f"{t}: {s['missing']} missing, {len(s['errors'])} errors, "
                                     f"{len(s['damaged'])} damaged" for t, s in bad.items()))
    return {"episodes": sum(s["complete"] for s in summaries.values()),
            "successes": sum(s["successes"] for s in summaries.values()),
            "wall_s_inner": round(sum(s["wall_s"] for s in summaries.values()), 1)}


def _collect_done(step: Step, ctx: Context) -> bool:
    n = get_preset(COLLECT_PRESETS, ctx.cmd.preset).demos_per_task
    return all(_store_complete(ctx.paths["demos"], [t], n, "expert_mode", ctx.cmd.mode, expert_plan=expert_plan(t))
               for t in ctx.tasks)


def _collect(step: Step, ctx: Context) -> dict:
    from fawam.collect.demos import collect_preset

    c = ctx.cmd
    return _check_collected(collect_preset(c.preset, ctx.tasks, ctx.paths["demos"], workers=c.workers,
                                           progress=c.progress, mode=c.mode, suite_version=c.suite_version))


def _interventions_policy(step: Step, ctx: Context) -> str:
    return str(ctx.final(step.spec, step.seed))


def _intervention_counts(preset: str) -> tuple[int, int]:
    """(nominal, perturbed) intervention episodes per task: the perturbed ones follow the nominal."""
    return get_preset(INTERVENTION_EPISODES, preset), get_preset(INTERVENTION_PERTURBED_EPISODES, preset)


def _interventions_done(step: Step, ctx: Context) -> bool:
    n = sum(_intervention_counts(ctx.cmd.preset))
    return _store_complete(interventions_root(ctx.cmd.out_dir, step.spec, step.seed), ctx.tasks, n, "policy",
                           _interventions_policy(step, ctx), operator_id=_operator_id())


def _operator_id() -> str:
    from fawam.sim.recovery import operator_id

    return operator_id("recovery")


def _set_aside_other_operator(root: Path) -> Path | None:
    """Interventions under `root` made by an operator with another config (or before episodes
    recorded it) are not mixed with this operator's: the directory is renamed, not deleted, to
    <root>.operator-<its id>; returns where it went (None: nothing to set aside)."""
    from fawam.data.store import EpisodeCorruptError, EpisodeStore, read_meta

    store, here = EpisodeStore(root), _operator_id()
    for task_dir in sorted(p for p in Path(root).glob("*") if p.is_dir()):
        for i in sorted(store.completed_indices(task_dir.name)):
            try:
                other = read_meta(store.path(task_dir.name, i)).get("operator_id")
            except EpisodeCorruptError:
                continue
            if other != here:
                return _set_aside(Path(root), f"operator-{other or 'unrecorded'}", "was made by another operator")
    return None


def _set_aside_other_config(cmd) -> Path | None:
    """An evaluation directory of this row made with another config (a corrector or policy
    retrained since: the step that made it ran again) is renamed to <dir>.config-<its id>."""
    from fawam.eval.config import config_id
    from fawam.eval.run import CONFIG_FILE

    have = _read_json(cmd.out_dir / CONFIG_FILE)
    want = expected_config_id(cmd)
    if have is None or want is None or config_id(have) == want:
        return None
    return _set_aside(cmd.out_dir, f"config-{config_id(have)}", "holds an evaluation with another config")


def _set_aside(path: Path, tag: str, why: str) -> Path:
    """Rename `path` to <path>.<tag> (never deleted: it may be someone's result); says so."""
    dest = Path(f"{path}.{tag}")
    if dest.exists():
        raise FileExistsError(f"{path} {why} and {dest} exists; move one of them away")
    path.rename(dest)
    print(f"fawam reproduce: {path} {why}; set aside as {dest}", flush=True)
    return dest


def _interventions(step: Step, ctx: Context) -> dict:
    from fawam.collect.interventions import collect_interventions
    from fawam.presets import INTERVENTION_FIRST_SEED

    c = ctx.cmd
    n, n_perturbed = _intervention_counts(c.preset)
    root, policy = interventions_root(c.out_dir, step.spec, step.seed), _interventions_policy(step, ctx)
    _set_aside_other_operator(root)
    out = {t: collect_interventions(t, n, root, policy=policy, workers=c.workers, first_seed=INTERVENTION_FIRST_SEED,
                                    progress=c.progress, perturbed_episodes=n_perturbed,
                                    suite_version=c.suite_version) for t in ctx.tasks}
    result = _check_collected(out)
    result["with_interventions"] = sum(s["with_interventions"] for s in out.values())
    return result


# ---- training ------------------------------------------------------------------------------------

TRAIN_DETAIL = ("step", "train_seconds", "train_seconds_before", "val_loss", "epochs")  # a training's ledger detail


def train_command(step: Step, ctx: Context):
    from fawam.train.command import TrainCommand

    spec, c = step.spec, ctx.cmd
    kw = {"stage": spec.stage, "preset": c.preset, "data": str(ctx.paths["demos"]), "out": str(ctx.runs(step.seed)),
          "tasks": tuple(c.tasks) if c.tasks else None, "progress": c.progress, "threads": c.threads,
          **spec.fields}
    if spec.stage == "residual":
        kw["intervention_data"] = (str(interventions_root(c.out_dir, spec.intervention_base, step.seed)),)
        kw["force_encoder"] = ("fresh" if spec.force_encoder == "fresh"
                               else str(ctx.final(spec.force_encoder, step.seed)))
    return TrainCommand(**kw)


def train_seed(step: Step, ctx: Context) -> int:
    """The seed (init, batches, noise) of the step's training: the preset's, plus the training seed
    index of a --train-seeds repeat."""
    return budget(ctx.cmd.preset, step.spec.stage).get("seed", 0) + step.seed


def train_overrides(step: Step, ctx: Context) -> dict:
    return {"seed": train_seed(step, ctx)} if step.seed else {}


def train_argv(cmd) -> list[str]:
    """`fawam train` options that parse back to `cmd` (cli.add_options' flag forms)."""
    argv = []
    for f in dataclasses.fields(cmd):
        v = getattr(cmd, f.name)
        if v is None or v == f.default:
            continue
        flag = "--" + f.metadata.get("flag", f.name.replace("_", "-"))
        if isinstance(v, bool):
            argv.append(flag if v else flag.replace("--", "--no-", 1))
        elif isinstance(v, (tuple, list)):
            argv += [flag, *map(str, v)]
        else:
            argv += [flag, str(v)]
    return argv


def _same_path(a, b) -> bool:
    """One directory: a checkpoint records its data root as given, relative or through a link."""
    return os.path.realpath(str(a)) == os.path.realpath(str(b))


def _run_dir(step: Step, ctx: Context) -> Path:
    return ctx.runs(step.seed) / (train_command(step, ctx).run_name or step.row)


def _train_done(step: Step, ctx: Context) -> bool:
    cmd = train_command(step, ctx)
    cfg = _read_json(_run_dir(step, ctx) / "final" / "config.json")
    if not cfg or cfg.get("stage") != cmd.stage or sorted(cfg.get("data", {}).get("tasks", ())) != sorted(ctx.tasks):
        return False
    b, train = budget(ctx.cmd.preset, cmd.stage), cfg.get("train", {})
    if train.get("seed", 0) != train_seed(step, ctx):
        return False
    if cmd.stage == "residual":
        roots = cfg["data"].get("root", [])
        return (train.get("epochs") == b["epochs"] and cfg.get("model", {}).get("variant") == cmd.variant
                and len(roots) == 1 and _same_path(roots[0], cmd.intervention_data[0])
                and cfg["data"].get("operator_ids") == [_operator_id()])
    return (cfg.get("step") == train.get("steps") == b["steps"] and train.get("batch_size") == b["batch_size"]
            and _same_path(cfg["data"].get("root"), cmd.data))


def _set_aside_other_teacher(run_dir: Path) -> Path | None:
    """A corrector run under `run_dir` trained on another operator's interventions (or before
    runs recorded it) is renamed to <run_dir>.operator-<its ids>, never resumed or deleted;
    returns where it went (None: nothing to set aside)."""
    cfg = _read_json(Path(run_dir) / "run.json") or {}
    other = cfg.get("data", {}).get("operator_ids")
    if not cfg or other == [_operator_id()]:
        return None
    return _set_aside(Path(run_dir), f"operator-{'+'.join(other) if other else 'unrecorded'}",
                      "was trained on another operator's interventions")


def _train(step: Step, ctx: Context) -> dict:
    cmd = train_command(step, ctx)
    if cmd.stage == "residual":    # a corrector taught by another operator is kept, not resumed
        _set_aside_other_teacher(_run_dir(step, ctx))
    n = ctx.cmd.train_processes
    if n > 1 and stage_entry(cmd.stage).threads is None:    # a stage with its own threads (3) runs alone, no DDP
        launch = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", str(n),
                  "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
                  "--main_process_port", str(29650 + os.getpid() % 1000), "-m", "fawam", "train"]
        seed = [f"--seed={v}" for v in train_overrides(step, ctx).values()]
        subprocess.run([*launch, *train_argv(dataclasses.replace(cmd, threads=cmd.threads or 1)), *seed], check=True)
        return {"processes": n}
    from fawam.train.command import run

    result = run(cmd, train_overrides(step, ctx))
    return {k: result.get(k) for k in TRAIN_DETAIL if k in result}


def lockstep_partners(step: Step, pending: list[Step], ctx: Context) -> list[Step]:
    """The pending steps `step` trains with in one process (fawam.train.command.run_together): the
    other decoder variants of stage 2 on the same video model, which then compute its hidden
    states once per step for all. Under `train_processes` > 1 each trains alone, as before."""
    if step.kind != "train" or step.spec.stage != "action" or ctx.cmd.train_processes > 1:
        return []
    return [s for s in pending if s is not step and s.kind == "train" and s.spec.stage == "action"
            and s.needs == step.needs and s.seed == step.seed]


def train_together(steps: list[Step], ctx: Context) -> list[dict]:
    """Run `steps` (a step and its lockstep partners) as one lockstep training; a detail per step."""
    from fawam.train.command import run_together

    results = run_together([train_command(s, ctx) for s in steps], [train_overrides(s, ctx) for s in steps])
    names = [s.name for s in steps]
    return [{**{k: r.get(k) for k in TRAIN_DETAIL if k in r},
             "trained_together": names, "feature_memo": r.get("feature_memo")} for r in results]


# ---- evaluation ----------------------------------------------------------------------------------

def eval_command(step: Step, ctx: Context, out: Path | None = None):
    from fawam.eval.config import EvalCommand

    s, c = step.spec, ctx.cmd
    policy = s.policy if s.policy.startswith("scripted:") else str(ctx.final(s.policy, step.seed))
    return EvalCommand(policy=policy, corrector=str(ctx.final(s.corrector, step.seed)) if s.corrector else None,
                       corrector_hz=s.corrector_hz, tasks=tuple(s.tasks), trials=s.trials,
                       perturbation=s.perturbation, tau=s.tau, latency_aware=s.latency_aware, workers=c.workers,
                       suite_version=c.suite_version,
                       out=str(out or eval_dir(step, ctx)), progress=c.progress)


def eval_dir(step: Step, ctx: Context) -> Path:
    return seed_root(ctx.cmd.out_dir, step.seed) / "eval" / step.row.removeprefix("eval_")


def expected_config_id(cmd, source=None) -> str | None:
    """The episode config id `fawam eval` would give `cmd` now (`source`: its policy already
    resolved); None while a checkpoint is missing."""
    from fawam.eval.config import config_id, episode_config, resolve_policy
    from fawam.files import to_jsonable

    try:
        source = resolve_policy(cmd) if source is None else source
    except FileNotFoundError:
        return None
    return config_id(to_jsonable(episode_config(cmd, source)))


def expected_step_config_id(step: Step, ctx: Context) -> str | None:
    """The episode config id an evaluation (or the drawn rollout) would have here now; None for
    other steps and while a checkpoint it needs is missing."""
    if step.kind not in ("eval", "trace"):
        return None
    return expected_config_id(eval_command(step, ctx, out=ctx.paths["trace"] if step.kind == "trace" else None))


def _eval_done(step: Step, ctx: Context) -> bool:
    from fawam.eval.run import INFO_FILE

    cmd = eval_command(step, ctx)
    info = _read_json(cmd.out_dir / INFO_FILE)
    if not info or info.get("config_id") != expected_config_id(cmd):
        return False
    have = {(e["task"], e["trial"]) for e in info["episodes"]}
    return all((t, i) in have for t in cmd.task_list for i in range(cmd.trials))


def _eval(step: Step, ctx: Context) -> dict:
    from fawam.eval.run import episode_path, run_eval
    from fawam.presets import EVAL_FIRST_SEED

    cmd = eval_command(step, ctx)
    _set_aside_other_config(cmd)
    kept = sum(episode_path(cmd.out_dir, t, EVAL_FIRST_SEED + i).is_file()
               for t in cmd.task_list for i in range(cmd.trials))
    info = run_eval(cmd)
    o = info["overall"]
    return {"successes": o["successes"], "episodes": o["episodes"], "config_id": info["config_id"],
            "episodes_run": o["episodes"] - kept}


# ---- the drawn rollout behind the wrench figure --------------------------------------------------

def _trace_done(step: Step, ctx: Context) -> bool:
    cmd = eval_command(step, ctx, out=ctx.paths["trace"])
    meta = _read_json(ctx.paths["trace"] / TRACE_FILE)
    return bool(meta) and (ctx.paths["trace"] / TRACE_ARRAYS).is_file() and \
        meta.get("config_id") == expected_config_id(cmd)


def _trace(step: Step, ctx: Context) -> dict:
    """One FAWAM episode (with its corrector, perturbed: where the corrector acts) drawn by the
    evaluation's own runner: measured filtered wrench, the decoder's predicted wrench and the gate."""
    import numpy as np

    from fawam.data.store import provenance
    from fawam.eval.config import resolve_policy
    from fawam.eval.rollout import TaskRunner
    from fawam.eval.video import predicted_wrench
    from fawam.files import to_jsonable, write_text_atomic

    cmd = eval_command(step, ctx, out=ctx.paths["trace"])
    cmd.validate()
    source = resolve_policy(cmd)
    task, seed = cmd.task_list[0], EVAL_FIRST_SEED
    runner = TaskRunner(task, cmd, render=True, source=source)
    try:
        record, drawing = runner.run(seed, draw=True)
    finally:
        runner.close()
    tr, out = drawing["trace"], ctx.paths["trace"]
    out.mkdir(parents=True, exist_ok=True)
    gates = np.array(drawing["gates"], dtype=np.float64).reshape(-1, 2)      # [calls, (t_s, gate)]
    np.savez_compressed(out / TRACE_ARRAYS, t_s=np.asarray(tr["t_s"]), measured=np.asarray(tr["wrench_filtered"]),
                        predicted=predicted_wrench(tr, drawing["chunks"]), gates=gates,
                        corrected=np.asarray(tr["corrected"]))
    meta = {"task": task, "seed": seed, "tau": cmd.tau, "command": dataclasses.asdict(cmd),
            "config_id": expected_config_id(cmd, source), "checkpoint_ids": source.checkpoint_ids,
            "provenance": provenance(), "record": record}
    write_text_atomic(out / TRACE_FILE, json.dumps(to_jsonable(meta, nonfinite_as_null=True), indent=1))
    return {"success": record["success"], "gate_activations": record["gate_activations"]}


# ---- dispatch ------------------------------------------------------------------------------------

_KINDS = {"collect": (_collect_done, _collect), "train": (_train_done, _train),
          "interventions": (_interventions_done, _interventions), "eval": (_eval_done, _eval),
          "trace": (_trace_done, _trace)}


def done(step: Step, ctx: Context) -> bool:
    return _KINDS[step.kind][0](step, ctx)


def execute(step: Step, ctx: Context) -> dict:
    return _KINDS[step.kind][1](step, ctx)
