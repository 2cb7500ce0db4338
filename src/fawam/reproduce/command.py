"""`fawam reproduce`: the paper's experiments in simulation, step by step, then report.md.

    fawam reproduce --preset small                            # everything, into runs/reproduce_small
    fawam reproduce --preset tiny --tasks wipe_vase --trials 1 --perturb-trials 1 --out /tmp/r
    fawam reproduce --preset small --only eval                # the evaluations (and what is missing below them)
    fawam reproduce --preset small --only main tau --trials 10
    fawam reproduce --preset small --report-only              # report.md from what has finished
    fawam reproduce --preset small --train-seeds 3            # every learned row trained 3 times

Steps (fawam.reproduce.plan), each the existing command on its artifact: demonstrations (`fawam
collect`), stages 0-2 and every variant (`fawam train`: action = FAWAM "Obs+Pre", obs_only, ge_act,
vla_none / vla_forcevla / vla_tavla), interventions on the trained FAWAM and GE-Act bases (`fawam
collect --interventions`), the FAWAM corrector and the Res-only one (`fawam train --stage
residual`), then every evaluation (`fawam eval`): Table 1's rows, the scripted reference rows,
Table 2's ablations, Table 3's perturbations, the tau sweep, the corrector at 120 Hz against
10 Hz, and latency-aware against ideal; and one drawn rollout for the wrench figure. A rerun
skips every step whose artifact is complete and valid (fawam.reproduce.steps) and resumes the
others; stages.json records each step's outcome and wall time, and report.md is written after
every run, also when it stops early. `--only` takes step names (collect, ae, ..., eval_fawam,
trace) or group names (train, baselines, interventions, residual, eval, main, reference,
ablation, perturbation, tau, corrector_hz, latency, seedN); the steps they rest on are run too
where they are not complete (a fresh machine rebuilds them), and a step whose inputs failed is
reported as blocked, not run with something else. Exit status 0 when every selected step is
complete, 1 when one failed or was blocked, 2 for bad options, 130 when interrupted.
"""

from __future__ import annotations

import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from fawam.sim.experts import EXPERT_MODES
from fawam.suite import DEFAULT_SUITE_VERSION, SUITE_VERSIONS, TASK_NAMES


def _help(text: str, **more) -> dict:
    return {"help": text, **more}


@dataclass
class ReproduceCommand:
    preset: Literal["tiny", "compact", "small", "paper"] = field(default="small", metadata=_help(
        "sizes and budgets (fawam.presets): tiny for tests, compact one training seed in <= 2.5 h on 2 CPU cores, "
        "small the first CPU reproduction (~10 h a seed), paper GPU scale"))
    out: str | None = field(default=None, metadata=_help("output directory (default runs/reproduce_<preset>)"))
    mode: str = field(default="noisy_force", metadata=_help(
        "the demonstrating scripted expert (fawam collect --mode)", choices=EXPERT_MODES))
    tasks: tuple[str, ...] | None = field(default=None, metadata=_help(
        "these tasks only, for every step (default: all four)", choices=TASK_NAMES))
    suite_version: str = field(default=DEFAULT_SUITE_VERSION, metadata=_help(
        "the suite every step runs on: v1 (the FR3 arm) or v0 (the floating tool)", choices=SUITE_VERSIONS))
    trials: int = field(default=20, metadata=_help("evaluation episodes per task and row (the paper: 20)"))
    perturb_trials: int = field(default=5, metadata=_help("perturbed episodes per task and row (the paper: 5)"))
    train_seeds: int = field(default=1, metadata=_help(
        "train and evaluate every learned row this many times, with training seeds 0..N-1 (init, batches, "
        "noise; the same demonstrations and evaluation seeds); seed k > 0 lives in <out>/seed<k>/, and the "
        "tables and claims pool the seeds and show each"))
    force_entry_rows: bool = field(default=False, metadata=_help(
        "also train and evaluate the FAWAM base with c_t entering as a token and as offsets + token (beyond "
        "the paper; trained in stage 2's lockstep)"))
    workers: int = field(default=2, metadata=_help("worker processes for collection and evaluation"))
    train_processes: int = field(default=1, metadata=_help(
        "training processes: 1 trains in this process; N > 1 runs stages 0-2 and the VLAs under "
        "`accelerate launch --num_processes N` (gloo on CPUs)"))
    threads: int | None = field(default=None, metadata=_help(
        "torch threads per training process (default: cores / processes; 1 where other jobs share the cores)"))
    only: tuple[str, ...] | None = field(default=None, metadata=_help(
        "run only these steps or groups (see above; default: every step)"))
    records: str | None = field(default=None, metadata=_help(
        "where each finished step's record is written (fawam.reproduce.records; default <out>/records): commit "
        "it, e.g. docs/results/<run>/records, and a rerun anywhere runs only the rows missing from it"))
    report_only: bool = field(default=False, metadata=_help("run nothing: write report.md from what has finished"))
    progress: bool = field(default=True, metadata=_help("progress bars (--no-progress: one log line per step)"))

    @property
    def out_dir(self) -> Path:
        return Path(self.out or f"runs/reproduce_{self.preset}")

    @property
    def records_dir(self) -> Path:
        return Path(self.records) if self.records else self.out_dir / "records"

    def validate(self) -> None:
        from fawam.reproduce.plan import all_names

        for name in ("trials", "perturb_trials", "train_seeds", "workers", "train_processes", "threads"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        unknown = [t for t in (self.tasks or ()) if t not in TASK_NAMES]
        if unknown:
            raise ValueError(f"unknown tasks {unknown}; valid: {list(TASK_NAMES)}")
        if self.mode not in EXPERT_MODES:
            raise ValueError(f"unknown expert mode {self.mode!r}; valid: {list(EXPERT_MODES)}")
        from fawam.reproduce.plan import build_plan, names

        valid = all_names() | names(build_plan(self))
        bad = [n for n in (self.only or ()) if n not in valid]
        if bad:
            raise ValueError(f"unknown step or group {bad} in --only; valid: {', '.join(sorted(valid))}")


def needed_steps(plan, complete, recorded, named=()) -> set[str]:
    """The steps that must run for the rows: an evaluation (or the drawn rollout) neither complete
    on disk nor recorded; a collection, training or intervention step not complete that such a
    step needs (directly or through others), has no dependant, or is named in `named`."""
    need: set[str] = set()
    for s in reversed(plan):
        if complete(s):
            continue
        if s.kind in ("eval", "trace"):
            if not recorded(s):
                need.add(s.name)
            continue
        deps = [d.name for d in plan if s.name in d.needs]
        if not deps or s.name in named or need.intersection(deps):
            need.add(s.name)
    return need


def completeness(plan, done, memo: dict[str, bool]):
    """step -> whether its artifact is complete here and so is everything it rests on: an
    evaluation on disk of a corrector taught by another operator (or of weights since retrained
    from other inputs) is not complete, and is neither skipped nor recorded under this run's key.
    `memo` caches the answers (step name -> bool); drop a name to ask again."""
    by_name = {s.name: s for s in plan}

    def complete(step) -> bool:
        if step.name not in memo:
            memo[step.name] = bool(done(step)) and all(complete(by_name[n]) for n in step.needs if n in by_name)
        return memo[step.name]

    return complete


def run_steps(plan, selected, ctx, ledger, book=None) -> dict[str, str]:
    """Run the selected steps in plan order; returns step name -> skipped | recorded | done | failed |
    blocked. With a record book (fawam.reproduce.records), each finished step's record is written
    as it finishes, and a step whose rows are all recorded is not run."""
    from fawam.reproduce.ledger import StageProgress, eta
    from fawam.reproduce.plan import dependants
    from fawam.reproduce.steps import done, execute, expected_step_config_id, lockstep_partners, train_together

    by_name = {s.name: s for s in plan}
    finished: dict[str, bool] = {}
    complete = completeness(plan, lambda s: done(s, ctx), finished)

    def recorded(step) -> bool:
        return book is not None and book.usable(step, expected_step_config_id(step, ctx))[0] is not None

    def keep_record(step, detail=None, wall=None, fresh=False) -> None:
        """A step's record, written when it ran, or when it is complete here and its record is
        missing or no longer fits this run (another recipe, other checkpoints)."""
        if book is None:
            return
        if step.kind == "collect":
            book.refresh_demos(ctx)
        if fresh or not recorded(step):
            if not fresh:
                entry = ledger.stages.get(step.name) or {}
                detail, wall = entry.get("detail"), entry.get("wall_s")
            book.write(step, ctx, detail, wall)

    for step in selected:           # up front, so that the ETA counts only the steps left to run
        complete(step)
    need = needed_steps(plan, complete, recorded, set(ctx.cmd.only or ()))
    progress = StageProgress(len(selected), ctx.cmd.progress)
    outcomes = {}
    try:
        for i, step in enumerate(selected):
            progress.start(step, eta([s for s in selected[i:] if s.name in need and not finished.get(s.name)],
                                     ledger.rates_s()))
            if complete(step):
                ledger.checked(step.name, step)
                keep_record(step)
                outcomes[step.name] = "skipped"
                progress.end(step, "complete, skipped", None)
                continue
            if step.name not in need:
                outcomes[step.name] = "recorded"
                progress.end(step, "recorded, skipped", None, f"in {book.root}" if step.kind in ("eval", "trace")
                             else "every row it feeds is recorded")
                continue
            missing = [n for n in step.needs if not complete(by_name[n])]
            if missing:
                ledger.record(step.name, status="blocked", needs=missing, wall_s=None, units=step.units,
                              rate_key=step.rate_key)
                outcomes[step.name] = "blocked"
                progress.end(step, "blocked", None, f"needs {', '.join(missing)} (not complete)")
                continue
            t0 = time.perf_counter()
            partners = lockstep_partners(step, [s for s in selected[i + 1:] if s.name in need and not complete(s)],
                                         ctx)
            for name in set().union(*(dependants(plan, s.name) for s in (step, *partners))):
                finished.pop(name, None)               # found complete on the old artifact: ask again
            try:
                if partners:          # trained in lockstep; each is recorded with its share of the time
                    details = train_together([step, *partners], ctx)
                    detail = details[0]
                else:
                    detail = execute(step, ctx)
                finished.pop(step.name, None)
                if not complete(step):
                    raise RuntimeError("the step ran but its artifact is not complete")
            except KeyboardInterrupt:
                raise
            except Exception as e:  # noqa: BLE001 - one failed step must not stop the independent ones
                wall = time.perf_counter() - t0
                traceback.print_exc(file=sys.stderr)
                error = f"{type(e).__name__}: {e}".strip().splitlines()[0][:400]
                ledger.record(step.name, status="failed", error=error, wall_s=round(wall, 2), units=step.units,
                              rate_key=step.rate_key)
                outcomes[step.name] = "failed"
                finished[step.name] = False
                progress.end(step, "FAILED", wall, error)
                continue
            # a training resumed from an earlier process counts that process's training time too
            wall = time.perf_counter() - t0 + (detail.get("train_seconds_before") or 0.0)
            share = wall / (len(partners) + 1)
            for p, d in zip(partners, details[1:] if partners else ()):
                finished.pop(p.name, None)
                if complete(p):
                    ledger.done(p.name, p, share, {**d, "group_wall_s": round(wall, 2)})
            ledger.done(step.name, step, share, {**detail, "group_wall_s": round(wall, 2)} if partners else detail)
            for p in (step, *partners):
                entry = ledger.stages.get(p.name) or {}
                keep_record(p, entry.get("detail"), entry.get("wall_s"), fresh=True)
            # what rests on a step that ran again is asked again: a row found complete on the old
            # artifact (an evaluation of the corrector before) must run on the new one
            need = needed_steps(plan, complete, recorded, set(ctx.cmd.only or ()))
            outcomes[step.name] = "done"
            progress.end(step, "done", wall, f"with {', '.join(p.name for p in partners)}" if partners else "")
    finally:
        progress.close()
    return outcomes


def run(cmd: ReproduceCommand) -> int:
    """Run (or, with report_only, only report) the reproduction; returns the exit status."""
    from fawam.reproduce.ledger import Ledger, now_iso
    from fawam.reproduce.plan import build_plan, select, with_needs
    from fawam.reproduce.records import RecordBook, run_key
    from fawam.reproduce.report import write_report
    from fawam.reproduce.steps import Context

    cmd.validate()
    plan = build_plan(cmd)
    ctx = Context(cmd, tuple(cmd.tasks) if cmd.tasks else TASK_NAMES)
    ledger = Ledger(ctx.paths["ledger"])
    book = RecordBook(cmd.records_dir, run_key(cmd, ctx.paths["demos"], ctx.tasks), plan)
    outcomes: dict[str, str] = {}
    try:
        if not cmd.report_only:
            ledger.data.update(preset=cmd.preset, mode=cmd.mode, tasks=list(ctx.tasks), started_at=now_iso())
            outcomes = run_steps(plan, with_needs(plan, select(plan, cmd.only)), ctx, ledger, book)
    except KeyboardInterrupt as e:          # Ctrl-C, or SIGTERM in a training (TrainingStopped)
        print(f"fawam reproduce: {e or 'interrupted; the same command resumes'}", file=sys.stderr)
        return getattr(e, "exit_status", 130)
    finally:                   # the report shows what has finished, also after a failure or Ctrl-C
        path = write_report(cmd, plan, ctx, ledger, book)
        print(f"{path}", flush=True)
    bad = {n: o for n, o in outcomes.items() if o in ("failed", "blocked")}
    if bad:
        print(f"fawam reproduce: {len(bad)} step(s) not complete: "
              + ", ".join(f"{n} ({o})" for n, o in bad.items()), file=sys.stderr)
    return 1 if bad else 0
