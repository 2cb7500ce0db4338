"""Records that outlive the machine: one small JSON per finished step, written as it finishes, into
a directory meant to be committed (`fawam reproduce --records docs/results/<run>/records`).

    book = RecordBook(root, run_key(cmd, ctx))
    book.write(step, ctx, detail)       # after a step finishes (or is found complete)
    book.row(step)                       # (record, None) or (None, why it cannot be used)

A record holds what the report reads and what it rests on, no videos and no weights:

    {"format", "step", "row", "kind", "training_seed", "key": {suite_version, preset, recipe_id,
     operator_id, mode, tasks, demos_id}, "provenance": {git_commit, fawam_version, written_utc},
     "wall_s", "detail", ...kind's fields}

an evaluation's adds its spec, config id, checkpoint ids (the module ids of the policy and the
corrector, so of every stage they rest on) and each episode's task, trial, seed, success, failure
reason, time to success and median chunk latency; a training's the module ids of its final
checkpoint; the demonstrations' their content id (`demos_id`: every file's sha256, seed and
outcome, not when or where they were made). The drawn rollout keeps its trace files beside.

A rerun reads them back (fawam.reproduce.command.run_steps): an evaluation whose record fits
this run is not run again, and a training or collection only its missing rows need is not run at
all. The report pools the records of several machines and sittings with what is on disk, and
refuses, saying which, a record whose suite, recipe, expert mode, tasks or demonstrations differ
from this run's, or whose operator differs where the step rests on its interventions (a changed
operator reruns the interventions, the correctors and their rows, and nothing else), or whose checkpoints differ from the ones on disk (a rebuild that was not bit for
bit) or from the other records of its training seed.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

from fawam.files import to_jsonable, write_text_atomic

FORMAT = "fawam.reproduce.record/1"
KEY_FIELDS = ("suite_version", "preset", "recipe_id", "operator_id", "mode", "tasks", "demos_id")
EPISODE_FIELDS = ("task", "trial", "seed", "success", "failure_reason", "time_to_success_s", "git_commit")
TRACE_FILES = ("trace.json", "trace.npz")


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def recipe(preset: str) -> dict:
    """Everything of `preset` that decides what is trained: demonstrations per task and image size,
    windows, model and VLA sizes, every stage's recipe, stage 3's epochs and intervention episodes.
    The operator who makes the interventions has its own id (operator_id): only the steps resting
    on them depend on it."""
    import dataclasses

    from fawam.presets import (COLLECT_PRESETS, INTERVENTION_EPISODES, INTERVENTION_PERTURBED_EPISODES,
                               RESIDUAL_EPOCHS, TRAIN_PRESETS, VLA_SIZES, WINDOW_PRESETS, get_preset, model_preset)

    return {"collect": dataclasses.asdict(get_preset(COLLECT_PRESETS, preset)),
            "windows": get_preset(WINDOW_PRESETS, preset).to_dict(), "model": model_preset(preset).to_dict(),
            "vla": get_preset(VLA_SIZES, preset), "train": dataclasses.asdict(get_preset(TRAIN_PRESETS, preset)),
            "residual_epochs": get_preset(RESIDUAL_EPOCHS, preset),
            "interventions": [get_preset(INTERVENTION_EPISODES, preset),
                              get_preset(INTERVENTION_PERTURBED_EPISODES, preset)]}


def recipe_id(preset: str) -> str:
    return _digest(recipe(preset))


def operator_id() -> str:
    """The simulated operator's id (fawam.sim.recovery.operator_id): its configuration, the
    teacher of the corrector."""
    from fawam.sim.recovery import operator_id as config_id

    return config_id("recovery")


def demos_id(root: Path, tasks) -> str | None:
    """The demonstrations' content id: each episode's task, index, seed, outcome and every file's
    sha256 (meta.json seals them), not its creation time or commit; None where any is missing."""
    from fawam.data.store import EpisodeCorruptError, EpisodeStore, read_meta

    store, h = EpisodeStore(root), hashlib.sha256()
    for task in sorted(tasks):
        done = sorted(store.completed_indices(task))
        if not done:
            return None
        for i in done:
            try:
                m = read_meta(store.path(task, i))
            except EpisodeCorruptError:
                return None
            files = {k: v["sha256"] for k, v in sorted(m.get("files", {}).items())}
            h.update(json.dumps([task, i, m.get("seed"), m.get("success"), files], sort_keys=True).encode())
    return h.hexdigest()[:16]


def run_key(cmd, demos_root: Path, tasks) -> dict:
    """What every record of this run must share to be pooled with it."""
    return {"suite_version": cmd.suite_version, "preset": cmd.preset, "recipe_id": recipe_id(cmd.preset),
            "operator_id": operator_id(), "mode": cmd.mode, "tasks": sorted(tasks), "demos_id": demos_id(demos_root, tasks)}


def key_difference(key: dict, ref: dict) -> str | None:
    """Why a record with `key` cannot be pooled with a run keyed `ref` (None: it can). An unknown
    demonstrations id (not collected here yet) matches any."""
    names = {"suite_version": "suite", "recipe_id": "recipe", "operator_id": "operator (the corrector's teacher)",
             "demos_id": "demonstrations", "mode": "expert mode"}
    for k in KEY_FIELDS:
        a, b = key.get(k), ref.get(k)
        if k == "demos_id" and (a is None or b is None):
            continue
        if a != b:
            return f"its {names.get(k, k)} differs ({a} here, {b} in this run)"
    return None


def _eval_spec(step) -> dict:
    s = step.spec
    return {"tasks": sorted(s.tasks), "trials": s.trials, "perturbation": s.perturbation, "tau": s.tau,
            "latency_aware": s.latency_aware, "corrector_hz": s.corrector_hz}


def compact_episodes(info: dict, tasks, trials: int) -> list[dict]:
    """The few fields of each eval_info.json episode the report reads (tasks x trials 0..trials-1)."""
    out = []
    for e in info.get("episodes", []):
        if e["task"] in tasks and e["trial"] < trials:
            c = {k: e.get(k) for k in EPISODE_FIELDS}
            c["chunk_latency_median_s"] = (e.get("chunk_latency_s") or {}).get("median")
            out.append(c)
    return sorted(out, key=lambda c: (c["task"], c["trial"]))


def as_eval_info(record: dict) -> dict:
    """An eval_info.json-shaped dict of an evaluation record (what results.row_result reads)."""
    eps = [{**{k: v for k, v in e.items() if k != "chunk_latency_median_s"},
            "chunk_latency_s": {"median": e.get("chunk_latency_median_s")}} for e in record["episodes"]]
    return {"config_id": record["config_id"], "checkpoint_ids": record["checkpoint_ids"],
            "seeds": record.get("seeds"), "episodes": eps}


class RecordBook:
    def __init__(self, root: Path, key: dict, plan=()):
        self.root, self.key = Path(root), dict(key)
        # the steps resting on the operator: its interventions and everything trained or run on them
        from fawam.reproduce.plan import dependants

        ops = {s.name for s in plan if s.kind == "interventions"}
        self.operated = ops.union(*(dependants(list(plan), n) for n in ops))

    def key_for(self, step) -> dict:
        """The key a record of `step` carries: the operator's id only where the step rests on its
        interventions; no demonstrations where it rests on nothing (a scripted row)."""
        key = dict(self.key)
        if step.name not in self.operated:
            key["operator_id"] = None
        if not step.needs and step.kind != "collect":
            key["demos_id"] = None
        return key

    def refresh_demos(self, ctx) -> None:
        """The demonstrations' id once they are collected here."""
        self.key["demos_id"] = demos_id(ctx.paths["demos"], ctx.tasks)

    def path(self, step_name: str) -> Path:
        return self.root / f"{step_name}.json"

    def read(self, step_name: str) -> dict | None:
        try:
            rec = json.loads(self.path(step_name).read_text())
        except (OSError, ValueError):
            return None
        return rec if rec.get("format") == FORMAT else None

    # ---- writing ----

    def write(self, step, ctx, detail: dict | None = None, wall_s: float | None = None) -> Path | None:
        """The record of a finished step (an evaluation also when found complete on disk)."""
        from fawam.data.store import provenance

        prov = provenance()
        rec = {"format": FORMAT, "step": step.name, "row": step.row.removeprefix("eval_"), "kind": step.kind,
               "training_seed": step.seed, "key": self.key_for(step),
               "provenance": {"git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"],
                              "fawam_version": prov["fawam_version"], "written_utc": _now()},
               "wall_s": wall_s, "detail": detail or {}}
        extra = getattr(self, f"_{step.kind}", None)
        more = extra(step, ctx) if extra else {}
        if more is None:
            return None
        rec.update(more)
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.path(step.name)
        write_text_atomic(path, json.dumps(to_jsonable(rec, nonfinite_as_null=True), indent=1, sort_keys=False) + "\n")
        return path

    def _eval(self, step, ctx) -> dict | None:
        from fawam.eval.run import INFO_FILE
        from fawam.reproduce.steps import eval_command

        cmd = eval_command(step, ctx)
        try:
            info = json.loads((cmd.out_dir / INFO_FILE).read_text())
        except (OSError, ValueError):
            return None
        s = step.spec
        runs = {"policy": None if s.policy.startswith("scripted:") else s.policy, "corrector": s.corrector}
        return {"label": step.label, "spec": _eval_spec(step), "runs": runs, "config_id": info.get("config_id"),
                "checkpoint_ids": info.get("checkpoint_ids"), "seeds": info.get("seeds"),
                "episodes": compact_episodes(info, step.spec.tasks, step.spec.trials)}

    def _train(self, step, ctx) -> dict:
        from fawam.reproduce.steps import _run_dir

        cfg = _read_json(_run_dir(step, ctx) / "final" / "config.json") or {}
        return {"modules": cfg.get("modules"), "steps": cfg.get("step"), "stage": step.spec.stage}

    def _collect(self, step, ctx) -> dict:
        return {"demos_id": self.key.get("demos_id")}

    def _trace(self, step, ctx) -> dict:
        src = ctx.paths["trace"]
        dest = self.root / "trace"
        dest.mkdir(parents=True, exist_ok=True)
        for name in TRACE_FILES:
            if (src / name).is_file():
                shutil.copyfile(src / name, dest / name)
        meta = _read_json(src / TRACE_FILES[0]) or {}
        return {"config_id": meta.get("config_id"), "checkpoint_ids": meta.get("checkpoint_ids")}

    # ---- reading ----

    def usable(self, step, expected_config_id: str | None = None) -> tuple[dict | None, str | None]:
        """(record, None) when `step`'s record can stand for the step in this run, else (None, why)."""
        rec = self.read(step.name)
        if rec is None:
            return None, None
        why = key_difference(rec.get("key", {}), self.key_for(step))
        if why is None and step.kind == "eval":
            if rec.get("spec") != _eval_spec(step):
                why = f"it was run with {rec.get('spec')}, this run asks for {_eval_spec(step)}"
            elif len(rec.get("episodes", [])) != len(step.spec.tasks) * step.spec.trials:
                why = f"it holds {len(rec.get('episodes', []))} of {len(step.spec.tasks) * step.spec.trials} episodes"
        if why is None and step.kind == "trace" and not all((self.trace_dir() / f).is_file() for f in TRACE_FILES):
            why = f"its files are missing from {self.trace_dir()}"
        if why is None and expected_config_id is not None and rec.get("config_id") != expected_config_id:
            why = (f"its checkpoints differ from the ones on disk (config {rec.get('config_id')}, here "
                   f"{expected_config_id}): they were not rebuilt bit for bit")
        return (None, why) if why else (rec, None)

    def trace_dir(self) -> Path:
        return self.root / "trace"


def checkpoint_conflicts(records: list[dict]) -> dict[str, str]:
    """step name -> why its record is refused: of the records given (trainings first, then the
    evaluations in plan order), one that names other weights for a training run of its seed than
    an earlier record does (two sittings whose rebuilds were not bit for bit)."""
    first: dict[tuple, tuple[str, str]] = {}
    bad = {}
    for rec in records:
        seed = rec.get("training_seed", 0)
        if rec.get("kind") == "train":
            pairs = [(rec["row"], rec.get("modules"))]
        else:
            ids, runs = rec.get("checkpoint_ids") or {}, rec.get("runs") or {}
            pairs = [(runs.get(role), ids.get(role)) for role in ("policy", "corrector")]
        for run, modules in pairs:
            if not run or not isinstance(modules, dict):
                continue
            k, digest = (seed, run), _digest(modules)
            if k in first and first[k][1] != digest:
                bad[rec["step"]] = f"its {run} checkpoint (seed {seed}) differs from the one {first[k][0]} rests on"
            first.setdefault(k, (rec["step"], digest))
    return bad


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _now() -> str:
    import time

    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
