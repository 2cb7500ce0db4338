"""What the report reads: each evaluation row's eval_info.json, cut to the tasks x trials this
reproduction asks for (a directory may hold more trials from another run), as success rates with
their Wilson intervals, times to success, failure reasons and provenance.

    row = row_result("fawam", "FAWAM", info, tasks, trials)      # from an eval_info.json dict
    rows = load_rows(plan, ctx, ledger)                           # every eval step: a row or "not run"

With --train-seeds N, a learned row is evaluated once per training seed; `load_rows` gives the
row pooled over the seeds that ran (`merge_seeds`: successes, episodes, times and failures added)
with each seed's overall success in `by_seed`, so every table and claim reads one row either way.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field

from fawam.eval.stats import success_stats


@dataclass
class Row:
    name: str
    label: str
    tasks: tuple = ()
    trials: int = 0
    note: str = ""                      # why it is not run, or what is partial / stale about it
    per_task: dict = field(default_factory=dict)    # task -> success_stats (tasks with records only)
    overall: dict | None = None
    times_s: dict = field(default_factory=dict)     # task -> [time to success of each success]
    failures: Counter = field(default_factory=Counter)
    latency_median_s: float | None = None
    config_id: str | None = None
    checkpoint_ids: dict | None = None
    git_commits: tuple = ()
    seeds: dict | None = None
    by_seed: dict = field(default_factory=dict)     # training seed -> overall success_stats (N > 1 seeds)
    seeds_planned: int = 1

    @property
    def ran(self) -> bool:
        return self.overall is not None

    @property
    def complete(self) -> bool:
        """Every planned episode ran (of every planned training seed)."""
        seeds = len(self.by_seed) or 1
        return self.ran and seeds == self.seeds_planned and \
            self.overall["episodes"] == len(self.tasks) * self.trials * seeds


def row_result(name: str, label: str, info: dict, tasks, trials: int) -> Row:
    """The row of an eval_info.json dict over tasks x trials 0..trials-1 (what of them it holds)."""
    tasks = tuple(tasks)
    eps = [e for e in info.get("episodes", []) if e["task"] in tasks and e["trial"] < trials]
    row = Row(name, label, tasks, trials, config_id=info.get("config_id"), checkpoint_ids=info.get("checkpoint_ids"),
              seeds=info.get("seeds"))
    if not eps:
        row.note = "not run (no episodes of these tasks and trials)"
        return row
    row.per_task = {t: success_stats(te) for t in tasks if (te := [e for e in eps if e["task"] == t])}
    row.overall = success_stats(eps)
    row.times_s = {t: [e["time_to_success_s"] for e in eps if e["task"] == t and e["success"]] for t in tasks}
    row.failures = Counter(e["failure_reason"] or "unknown" for e in eps if not e["success"])
    lat = sorted(e["chunk_latency_s"]["median"] for e in eps if (e.get("chunk_latency_s") or {}).get("median")
                 is not None)
    row.latency_median_s = lat[len(lat) // 2] if lat else None
    row.git_commits = tuple(sorted({str(e.get("git_commit")) for e in eps}))
    if not row.complete:
        row.note = f"partial: {len(eps)} of {len(tasks) * trials} episodes"
    return row


NOT_POOLED = "record not pooled"     # a row's note where its record was refused (merge_seeds reads it)


def pooled(stats: list[dict]) -> dict:
    """success_stats of several rows (or seeds) taken together: successes and episodes added."""
    from fawam.eval.stats import wilson_interval

    k, n = sum(s["successes"] for s in stats), sum(s["episodes"] for s in stats)
    return {"successes": k, "episodes": n, "success_rate": k / n, "wilson_95": list(wilson_interval(k, n))}


def merge_seeds(rows: dict[int, Row]) -> Row:
    """One row from the same row's evaluations under several training seeds (seed -> Row): the
    ones that ran pooled, each seed's overall kept in `by_seed`; the note names the seeds missing."""
    first = rows[min(rows)]
    ran = {k: r for k, r in sorted(rows.items()) if r.ran}
    out = Row(first.name, first.label, first.tasks, first.trials, config_id=None, seeds=first.seeds,
              seeds_planned=len(rows))
    if not ran:
        out.note = first.note
        return out

    out.by_seed = {k: r.overall for k, r in ran.items()}
    out.overall = pooled(list(out.by_seed.values()))
    out.per_task = {t: pooled([r.per_task[t] for r in ran.values() if t in r.per_task]) for t in first.tasks
                    if any(t in r.per_task for r in ran.values())}
    out.times_s = {t: [x for r in ran.values() for x in r.times_s.get(t, [])] for t in first.tasks}
    out.failures = sum((r.failures for r in ran.values()), Counter())
    lat = sorted(r.latency_median_s for r in ran.values() if r.latency_median_s is not None)
    out.latency_median_s = lat[len(lat) // 2] if lat else None
    out.git_commits = tuple(sorted({c for r in ran.values() for c in r.git_commits}))
    out.checkpoint_ids = {f"seed {k}": r.checkpoint_ids for k, r in ran.items()}
    out.config_id = ", ".join(str(r.config_id) for r in ran.values())
    notes = [f"seed {k}: {r.note}" for k, r in ran.items() if r.note]
    refused = {k: r.note for k, r in rows.items() if k not in ran and NOT_POOLED in r.note}
    notes += [f"seed {k}: {note}" for k, note in refused.items()]     # says which record, and why
    missing = [str(k) for k in rows if k not in ran and k not in refused]
    if missing:
        notes.append(f"training seeds {', '.join(missing)} not run")
    out.note = "; ".join(notes)
    return out


def load_rows(plan, ctx, ledger, book=None) -> dict[str, Row]:
    """Every eval step of the plan as a row (pooled over training seeds): from its eval_info.json,
    else from its record in `book` (fawam.reproduce.records: another machine or sitting); rows
    with neither say why not, and a record that cannot be pooled says why."""
    by_row: dict[str, dict[int, Row]] = {}
    for step, row in _load_step_rows(plan, ctx, ledger, book):
        by_row.setdefault(row.name, {})[step.seed] = row
    return {name: seeds[0] if len(seeds) == 1 else merge_seeds(seeds) for name, seeds in by_row.items()}


def _records_in_use(plan, ctx, book) -> tuple[dict, dict]:
    """(step name -> usable record, step name -> why a record is refused) for the plan's evaluations:
    refused when its key or checkpoints do not fit this run, or when it names other weights for a
    training run than the seed's other records do."""
    from fawam.reproduce.records import checkpoint_conflicts
    from fawam.reproduce.steps import expected_step_config_id

    usable, refused = {}, {}
    if book is None:
        return usable, refused
    for step in plan:
        if step.kind != "eval":
            continue
        rec, why = book.usable(step, expected_step_config_id(step, ctx))
        if rec is not None:
            usable[step.name] = rec
        elif why:
            refused[step.name] = why
    trains = [r for s in plan if s.kind == "train" and (r := book.read(s.name)) is not None
              and book.usable(s)[0] is not None]
    for name, why in checkpoint_conflicts(trains + list(usable.values())).items():
        if name in usable:
            refused[name] = why
            del usable[name]
    return usable, refused


def _load_step_rows(plan, ctx, ledger, book=None):
    from fawam.eval.run import INFO_FILE
    from fawam.reproduce.records import as_eval_info
    from fawam.reproduce.steps import eval_command, eval_dir, expected_config_id

    """(step, row) of every eval step."""
    usable, refused = _records_in_use(plan, ctx, book)
    for step in (s for s in plan if s.kind == "eval"):
        name = step.row.removeprefix("eval_")
        entry = ledger.stages.get(step.name, {})
        why = {"failed": f"failed: {entry.get('error', '')}", "blocked": f"blocked: needs {', '.join(entry.get('needs', []))}"}
        path = eval_dir(step, ctx) / INFO_FILE
        try:
            info = json.loads(path.read_text())
        except (OSError, ValueError):
            info = None
        expected = expected_config_id(eval_command(step, ctx)) if info is not None else None
        if info is None or info.get("config_id") != expected:
            if step.name in usable:          # recorded by another machine or sitting
                rec = usable[step.name]
                row = row_result(name, step.label, as_eval_info(rec), step.spec.tasks, step.spec.trials)
                row.note = "; ".join(filter(None, [row.note, f"from the records ({rec['provenance'].get('written_utc')})"]))
                yield step, row
                continue
            notes = [f"{NOT_POOLED}: {refused[step.name]}"] if step.name in refused else []
            if info is None:
                notes.insert(0, "not run" + (f" ({why[entry['status']]})" if entry.get("status") in why else ""))
            else:        # made with other checkpoints or settings: not this run's row
                notes.insert(0, f"not run with this run's checkpoints and settings (stale {INFO_FILE}, config "
                                f"{info.get('config_id')}; expected {expected})")
            yield step, Row(name, step.label, step.spec.tasks, step.spec.trials, note="; ".join(notes))
            continue
        row = row_result(name, step.label, info, step.spec.tasks, step.spec.trials)
        if entry.get("status") in why:          # the numbers on disk predate a failed rerun
            row.note = "; ".join(filter(None, [row.note, f"last attempt {why[entry['status']]}"]))
        yield step, row


# ---- formatting ----------------------------------------------------------------------------------

def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def cell(s: dict | None) -> str:
    """'k/n' of a success_stats dict."""
    return "-" if s is None else f"{s['successes']}/{s['episodes']}"


def rate_ci(s: dict | None) -> str:
    """'k/n = r% [lo, hi]' with the 95% Wilson interval in percent."""
    if s is None:
        return "not run"
    lo, hi = s["wilson_95"]
    return f"{cell(s)} = {pct(s['success_rate'])} [{100 * lo:.0f}, {100 * hi:.0f}]"


def mean_sd(values: list[float]) -> tuple[float, float | None]:
    m = sum(values) / len(values)
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else None
    return m, sd
