"""report.md of a reproduction, from whatever has finished: our tables beside the paper's, the
claims with their verdicts, execution times, failure reasons, figures, the decisions taken, the
steps' wall times, and the config, seeds, checkpoint ids and git commits behind every number.
Rows that have not run say so ("not run", with the reason the ledger knows).

results.json beside it holds the same rows and verdicts as data (`results_data`), so a later
comparison (another suite version, more training seeds) reads numbers, not markdown.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from fawam.reproduce import claims as claims_mod
from fawam.reproduce import figures
from fawam.reproduce.ledger import format_s
from fawam.reproduce.paper import EXECUTION_TIME_S, TABLE3, paper_overall, paper_per_task
from fawam.reproduce.plan import (ABLATION_ROWS, FAST_CORRECTOR_HZ, FORCE_ENTRY_ROWS, MAIN_ROWS, PAPER_CORRECTOR_HZ,
                                  REFERENCE_ROWS, TAU_SWEEP, TAU_TASKS, budget, tau_row)
from fawam.train.table import STAGE_TABLE
from fawam.reproduce.results import cell, load_rows, mean_sd, rate_ci
from fawam.suite import TASK_NAMES

SHORT = {"erase_whiteboard": "Erase", "peel_cucumber": "Peel", "pivot_box": "Pivot", "wipe_vase": "Wipe"}

DECISIONS = """\
- **Demonstrations**: one store, collected by the `{mode}` scripted expert, trains every variant
  (stages 0-2, GE-Act, Obs, the three VLAs) with the same seeds and the preset's steps x batch.
- **Res-only (Table 2's "Res")**: the paper (App. A.2) gives the residual-only corrector c_t, the
  upcoming base actions and proprio, "using the same frozen force encoder", on the base without
  Obs or Pre, i.e. GE-Act. GE-Act has no force encoder, so c_t comes from a seeded, frozen,
  randomly initialised encoder (`--force-encoder fresh`): FAWAM's trained encoder would carry
  force training into the row meant to have none. Its interventions are the simulated operator
  correcting the *GE-Act* base (as FAWAM's corrector learns from interventions on FAWAM's base),
  with the same episode count and seeds.
- **tau = 0.8** is the FAWAM row itself (the paper's threshold); the sweep adds the other four.
- **Claims** are decided by the rule in `fawam/reproduce/claims.py` (quoted under the claims
  table): a difference counts only when the 95% Wilson intervals do not overlap.
- **Beyond the paper**: the corrector at {fast:g} Hz against {paper:g} Hz on the perturbation seeds,
  and every main-table row latency-aware (inference costs its measured wall time) against ideal.
"""


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _paper_pct(name: str) -> str:
    """The paper's average as it prints it (two decimals: 48.75%)."""
    p = paper_overall(name)
    return "-" if p is None else f"{100 * p:.2f}%"


def _paper_cells(name: str, tasks) -> tuple[list[str], str]:
    p = paper_per_task(name)
    if p is None:
        return ["-"] * len(tasks), "-"
    succ, n = p
    return [f"{succ[TASK_NAMES.index(t)]}/{n}" for t in tasks], _paper_pct(name)


def seed_spread(row) -> str:
    """'; seeds 0, 1, 2: 72/80, 62/80, 70/80, spread 12.5 points' for a row of several training
    seeds; '' for one."""
    if len(row.by_seed) < 2:
        return ""
    rates = [s["success_rate"] for s in row.by_seed.values()]
    return (f"; seeds {', '.join(map(str, row.by_seed))}: {', '.join(cell(s) for s in row.by_seed.values())}, "
            f"spread {100 * (max(rates) - min(rates)):.1f} points")


def _row_cells(row, tasks) -> list[str]:
    if row is None or not row.ran:
        return ["not run"] * len(tasks) + [row.note if row is not None else "not run"]
    return [cell(row.per_task.get(t)) for t in tasks] + \
        [rate_ci(row.overall) + seed_spread(row) + (f" ({row.note})" if row.note else "")]


def _success_table(rows, names_labels, tasks, paper_col: str | None) -> str:
    """Successes per task and overall; with `paper_col`, the paper's per task and average beside them."""
    header = ["row", *[SHORT[t] for t in tasks], "overall (95% Wilson)"]
    header += [f"paper {paper_col}", "paper overall"] if paper_col else []
    body = []
    for name, label in names_labels:
        paper_tasks, paper_all = _paper_cells(name, tasks)
        body.append([label, *_row_cells(rows.get(name), tasks), *([" ".join(paper_tasks), paper_all] if paper_col
                                                                   else [])])
    return _table(header, body)


def _ablation_table(rows, tasks) -> str:
    header = ["Obs", "Pre", "Res", "row", *[SHORT[t] for t in tasks], "overall (95% Wilson)", "paper overall"]
    body = []
    for (obs, pre, res), name in ABLATION_ROWS:
        r = rows.get(name)
        marks = ["x" if f else "" for f in (obs, pre, res)]
        body.append([*marks, r.label if r else name, *_row_cells(r, tasks), _paper_pct(name)])
    return _table(header, body)


def _tau_table(rows, tau_tasks) -> str:
    body = []
    for t in TAU_SWEEP:
        r = rows.get(tau_row(t))
        body.append([f"{t:g}", *[rate_ci(r.per_task.get(task)) if r and r.ran else (r.note if r else "not run")
                                 for task in tau_tasks]])
    return _table(["tau", *[SHORT[t] for t in tau_tasks]], body)


def _latency_table(rows) -> str:
    body = []
    for name, label, _, _ in MAIN_ROWS:
        ideal, lat = rows.get(name), rows.get(f"{name}_latency")
        ok = ideal is not None and ideal.ran and lat is not None and lat.ran
        diff = f"{100 * (lat.overall['success_rate'] - ideal.overall['success_rate']):+.1f}" if ok else "-"
        med = f"{1000 * lat.latency_median_s:.0f} ms" if lat and lat.latency_median_s is not None else "-"
        body.append([label, rate_ci(ideal.overall) if ideal and ideal.ran else "not run",
                     rate_ci(lat.overall) if lat and lat.ran else (lat.note if lat else "not run"), diff, med])
    return _table(["row", "ideal", "latency-aware", "difference (points)", "median chunk latency"], body)


def _time_table(rows, tasks) -> str:
    body = []
    for _, name in ABLATION_ROWS:
        r = rows.get(name)
        cells = []
        for t in tasks:
            ts = r.times_s.get(t, []) if r and r.ran else []
            if ts:
                m, sd = mean_sd(ts)
                cells.append(f"{m:.1f}" + (f" +/- {sd:.1f}" if sd is not None else "") + f" (n={len(ts)})")
            else:
                cells.append("-" if r and r.ran else "not run")
        paper = EXECUTION_TIME_S.get(name)
        body.append([r.label if r else name, *cells, " ".join(f"{paper[TASK_NAMES.index(t)]:.1f}" for t in tasks)
                     if paper else "-"])
    return _table(["row", *[f"{SHORT[t]} (s)" for t in tasks], "paper (s)"], body)


def _failure_table(rows, names) -> str:
    body = [[rows[n].label, ", ".join(f"{k} {v}" for k, v in sorted(rows[n].failures.items())) or "none"]
            for n in names if n in rows and rows[n].ran]
    return _table(["row", "failed episodes by reason"], body) if body else "not run"


def _stages_table(plan, ledger, book=None) -> str:
    body, recorded = [], 0.0
    for s in plan:
        e = ledger.stages.get(s.name)
        rec = book.read(s.name) if book is not None and e is None else None
        if rec is not None:              # run on another machine or in another sitting
            wall = rec.get("wall_s")
            recorded += wall or 0
            body.append([s.name, "recorded", "-" if wall is None else f"{wall:.1f}",
                         rec["provenance"].get("written_utc", "-"), f"commit {rec['provenance'].get('git_commit')}"])
            continue
        if e is None:
            body.append([s.name, "not run", "-", "-", ""])
            continue
        wall = "-" if e.get("wall_s") is None else f"{e['wall_s']:.1f}"
        status = e["status"]
        note = e.get("error") or (f"needs {', '.join(e['needs'])}" if e.get("needs") else "") or \
            (e.get("detail") or {}).get("note", "")
        if status == "blocked" and (needs := e.get("needs")) and \
                all(ledger.stages.get(n, {}).get("status") == "done" for n in needs):
            # blocked in an earlier invocation; a report written while the run goes on says so
            status, note = "pending", f"was blocked on {', '.join(e['needs'])}, which finished since"
        body.append([s.name, status, wall, e.get("finished_at", "-"), note.replace("|", "/")[:160]])
    total = sum(e.get("wall_s") or 0 for e in ledger.stages.values())
    more = f"; and {recorded:.0f} s ({format_s(recorded)}) recorded elsewhere" if recorded else ""
    return _table(["step", "status", "wall (s)", "finished", "note"], body) + \
        f"\n\nTotal wall time: {total:.0f} s ({format_s(total)}) here{more}."


def _provenance_table(rows) -> str:
    body = []
    for r in rows.values():
        if not r.ran:
            continue
        def modules(ids: dict, key: str) -> str:
            m = ids.get(key)
            return m if isinstance(m, str) else ", ".join(f"{k} {v}" for k, v in sorted((m or {}).items())) or "-"

        per_seed = r.checkpoint_ids if r.by_seed else {"": r.checkpoint_ids}   # merge_seeds: "seed k" -> ids

        def across_seeds(key: str) -> str:
            return "; ".join((f"{s}: " if s else "") + modules(i or {}, key) for s, i in per_seed.items())

        pol, cor = across_seeds("policy"), across_seeds("corrector")
        seeds = r.seeds or {}
        body.append([r.name, r.config_id or "-", pol, cor, ", ".join(r.git_commits),
                     f"{seeds.get('first')} + 0..{r.trials - 1}"])
    return _table(["row", "config id", "policy modules", "corrector modules", "git commit", "seeds"], body) \
        if body else "not run"


def _config_section(cmd, commit) -> str:
    from fawam.presets import (COLLECT_PRESETS, EVAL_FIRST_SEED, INTERVENTION_EPISODES, INTERVENTION_FIRST_SEED,
                               INTERVENTION_PERTURBED_EPISODES)

    p = cmd.preset
    b = {s: budget(p, s) for s in STAGE_TABLE}
    lines = [f"- command: `{json.dumps(dataclasses.asdict(cmd), sort_keys=True)}`",
             f"- git commit now: `{commit.get('git_commit')}` (dirty: {commit.get('git_dirty')})",
             f"- demonstrations: {COLLECT_PRESETS[p].demos_per_task} per task, seeds 0..; interventions: "
             f"{INTERVENTION_EPISODES[p]} nominal + {INTERVENTION_PERTURBED_EPISODES[p]} perturbed per task, seeds "
             f"{INTERVENTION_FIRST_SEED}..; evaluation seeds "
             f"{EVAL_FIRST_SEED} + trial",
             "- training budgets (steps x batch, seed): " + ", ".join(
                 f"{s} {v['steps']} x {v['batch_size']} (seed {v['seed']})" for s, v in b.items() if "steps" in v)
             + f"; stage 3: {b['residual']['epochs']} epochs",
             "- every variant (action, obs_only, ge_act, vla_*) trains with the action stage's steps x batch",
             f"- training seeds: {cmd.train_seeds} (seed k adds k to every training's seed above; seed k > 0 "
             "under seed<k>/; each learned row pools its seeds' episodes, the spread is shown)"]
    return "\n".join(lines)


def _row_data(row) -> dict:
    """A Row as JSON: what ran, per task and per training seed, and where it came from."""
    return {"label": row.label, "ran": row.ran, "complete": row.complete, "note": row.note,
            "overall": row.overall, "per_task": row.per_task, "by_seed": {str(k): v for k, v in row.by_seed.items()},
            "failures": dict(sorted(row.failures.items())), "times_to_success_s": row.times_s,
            "latency_median_s": row.latency_median_s, "config_id": row.config_id,
            "checkpoint_ids": row.checkpoint_ids, "git_commits": list(row.git_commits), "eval_seeds": row.seeds}


def results_data(cmd, rows, verdicts, prov) -> dict:
    """results.json: the command, the commit, every row (`_row_data`) and every claim's verdict."""
    return {"command": dataclasses.asdict(cmd), "git_commit": prov.get("git_commit"),
            "rows": {name: _row_data(r) for name, r in rows.items()},
            "claims": [dataclasses.asdict(v) for v in verdicts]}


def write_report(cmd, plan, ctx, ledger, book=None) -> Path:
    from fawam.data.store import provenance

    p = ctx.paths
    rows = load_rows(plan, ctx, ledger, book)
    tasks = ctx.tasks
    tau_tasks = tuple(t for t in TAU_TASKS if t in tasks)
    verdicts = claims_mod.evaluate_claims(rows, tau_tasks)
    fig = p["figures"]
    main_names = [n for n, *_ in MAIN_ROWS]
    abl_names = [n for _, n in ABLATION_ROWS]
    trace_meta, trace_dir = {}, p["trace"]
    if book is not None and not (trace_dir / "trace.json").is_file():
        trace_dir = book.trace_dir()              # drawn on another machine or in another sitting
    try:
        trace_meta = json.loads((trace_dir / "trace.json").read_text())
    except (OSError, ValueError):
        pass
    drawn = {
        "success_main.png": figures.success_bars(rows, main_names, fig / "success_main.png", "Table 1 rows"),
        "success_ablation.png": figures.success_bars(rows, abl_names, fig / "success_ablation.png", "Table 2 rows"),
        "execution_time.png": figures.time_bars(rows, abl_names, tasks, fig / "execution_time.png"),
        "tau.png": figures.tau_curve(rows, TAU_SWEEP, tau_row, tau_tasks, fig / "tau.png"),
        "wrench_trace.png": figures.wrench_trace(trace_dir / "trace.npz", trace_meta, fig / "wrench_trace.png"),
        "failures.png": figures.failure_bars(rows, main_names + ["obs_only", "res_only", "fawam_base_perturb",
                                                                 "fawam_perturb"], fig / "failures.png"),
    }
    prov = provenance()
    perturb = [(n, rows[n].label if n in rows else n) for n in TABLE3] + \
        [("fawam_perturb_hz120", rows["fawam_perturb_hz120"].label if "fawam_perturb_hz120" in rows else "120 Hz")]
    md = [
        f"# FAWAM reproduction in simulation: preset `{cmd.preset}`",
        "",
        f"Simulated tasks ({', '.join(tasks)}), demonstrations by the `{cmd.mode}` expert, {cmd.trials} trials "
        f"per task ({cmd.perturb_trials} perturbed). The paper's numbers are real-robot results (20 trials per "
        "task, 5 perturbed), quoted from its tables beside ours (\"paper overall\" is its average over its four "
        "tasks); they are not expected to match a simulation. "
        "Intervals are 95% Wilson score intervals. Rows that have not run say \"not run\".",
        "", f"Git commit: `{prov.get('git_commit')}`.", "",
        "## Main results (paper Table 1)", "", _success_table(rows, [(n, lab) for n, lab, *_ in MAIN_ROWS], tasks,
                                                              "Table 1"),
        "", "Reference rows (scripted experts as 1 Hz open-loop chunk policies; not in the paper):", "",
        _success_table(rows, [(n, lab) for n, lab, *_ in REFERENCE_ROWS], tasks, None),
        "", "## Ablations (paper Table 2)", "", _ablation_table(rows, tasks),
        "", "## Perturbations (paper Table 3)", "", _success_table(rows, perturb, tasks, "Table 3"),
        "", f"The last row is the corrector at {FAST_CORRECTOR_HZ:g} Hz instead of {PAPER_CORRECTOR_HZ:g} Hz on the "
        "same perturbation seeds (beyond the paper).",
        "", "## Gate threshold tau (paper Appendix figure; its values are not in the text)", "",
        _tau_table(rows, tau_tasks) if tau_tasks else "not run: no tau task (Peel Cucumber, Wipe Vase) in --tasks",
        "", "## Latency-aware against ideal inference (beyond the paper)", "", _latency_table(rows),
        *(["", "## Where c_t enters the decoder (beyond the paper; `--force-entry-rows`)", "",
           "The FAWAM base without a corrector, c_t from the same force encoder entering as the paper's AdaLN "
           "offsets, as one more token the chunk attends to (TA-VLA's way), or both; TA-VLA-style for reference.",
           "", _success_table(rows, [(n, lab) for n, lab, *_ in FORCE_ENTRY_ROWS] + [("tavla", "TA-VLA-style")],
                              tasks, None)] if getattr(cmd, "force_entry_rows", False) else []),
        "", "## Claims", "",
        _table(["claim", "paper", "ours", "verdict"],
               [[v.claim, v.paper, v.ours.replace("|", "/"), f"**{v.verdict}**"] for v in verdicts]),
        "", "Rule (fawam/reproduce/claims.py):", "",
        "\n".join("> " + line for line in claims_mod.__doc__.strip().splitlines()),
        "", "## Execution time (paper Figure \"Execution time comparison\")", "",
        "Mean time to success +/- sample standard deviation over the successful episodes (n of them).", "",
        _time_table(rows, tasks),
        "", "## Failure reasons", "", _failure_table(rows, list(rows)),
        "", "## Figures", "",
        *[f"![{name}](figures/{name})" if path else f"- {name}: not drawn (its rows have not run)"
          for name, path in drawn.items()],
        "", "## Decisions", "", DECISIONS.format(mode=cmd.mode, fast=FAST_CORRECTOR_HZ, paper=PAPER_CORRECTOR_HZ),
        "## Stages (wall time, stages.json)", "", _stages_table(plan, ledger, book),
        "", "## Config, seeds, checkpoints, commits", "", _config_section(cmd, prov), "",
        _provenance_table(rows), "",
    ]
    p["report"].parent.mkdir(parents=True, exist_ok=True)
    from fawam.files import write_text_atomic

    write_text_atomic(p["results"], json.dumps(results_data(cmd, rows, verdicts, prov), indent=1, sort_keys=True))
    write_text_atomic(p["report"], "\n".join(md))
    return p["report"]
