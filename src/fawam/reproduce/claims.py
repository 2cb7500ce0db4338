"""Each claim of the paper checked against our rows by a rule written down here.

Success rates (claims 1-6). "A beats B" HOLDS when A's rate is above B's and their 95% Wilson
intervals do not overlap (lo_A > hi_B); it DOES NOT HOLD when the intervals do not overlap the
other way (hi_A < lo_B); otherwise it is WITHIN NOISE, whichever way the rates point (the
direction is stated). Non-overlap of two 95% intervals is a conservative test (about p < 0.01
for two proportions), chosen so that a one- or two-episode difference is never called a win.
Rows pooled for a group claim add their successes and episodes.

Times to success (claim 7). "A completes faster than B": over the tasks where both have at least
two successes, the mean over tasks of (B's mean time - A's mean time), with a normal-approximation
95% interval from the per-task sample variances (Welch). HOLDS when the interval is above 0, DOES
NOT HOLD when below, WITHIN NOISE otherwise; NOT RUN without such a task. Times are only
comparable next to success (paper App. "Task-wise ablation-time"), so they are a separate claim.

A claim is NOT RUN when a row it needs has no episodes; a claim over several comparisons does not
hold if one does not, holds if all hold, and is within noise otherwise.

Training seeds (`--train-seeds N`). A learned row's rate pools its N trainings' episodes, and that
pooled interval counts episodes, not trainings: it does not see how much a retrain moves a row.
So with two or more seeds on both sides, a success claim HOLDS (or DOES NOT HOLD) only if the
interval rule says so on the pooled rates *and* A's rate is above (below) B's in every training
seed, seed k against seed k; otherwise it is WITHIN NOISE. Each seed's rates are shown. The tau
and time claims read the pooled rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fawam.eval.stats import Z_95
from fawam.reproduce.paper import CLAIMS
from fawam.reproduce.plan import HEADLINE_TAU, TAU_SWEEP, tau_row
from fawam.reproduce.results import Row, mean_sd, pooled, rate_ci

HOLDS, FAILS, NOISE, NOT_RUN = "holds", "does not hold", "within noise", "not run"


@dataclass
class Verdict:
    key: str
    claim: str
    verdict: str
    ours: str
    paper: str


def beats(a: dict, b: dict) -> str:
    """Does rate a beat rate b (success_stats dicts)? The module's interval rule."""
    if a["wilson_95"][0] > b["wilson_95"][1]:
        return HOLDS
    if a["wilson_95"][1] < b["wilson_95"][0]:
        return FAILS
    return NOISE


def _seed_rates(rows: dict[str, Row], names: list[str]) -> dict[int, float] | None:
    """Training seed -> the rate of `names` pooled within that seed; None unless every row has the
    same two or more seeds."""
    seeds = [set(rows[r].by_seed) for r in names]
    if len(seeds[0]) < 2 or any(s != seeds[0] for s in seeds):
        return None
    return {k: pooled([rows[r].by_seed[k] for r in names])["success_rate"] for k in sorted(seeds[0])}


def across_seeds(verdict: str, rows: dict[str, Row], a: list[str], b: list[str]) -> tuple[str, str]:
    """The pooled verdict, kept only where every training seed agrees (the module's seed rule);
    (verdict, the per-seed rates as text, empty with one seed)."""
    ra, rb = _seed_rates(rows, a), _seed_rates(rows, b)
    if ra is None or rb is None or ra.keys() != rb.keys():
        return verdict, ""
    text = "; per training seed " + ", ".join(f"{100 * ra[k]:.0f} vs {100 * rb[k]:.0f}" for k in ra)
    if verdict == HOLDS and not all(ra[k] > rb[k] for k in ra):
        return NOISE, text + " (not above in every seed)"
    if verdict == FAILS and not all(ra[k] < rb[k] for k in ra):
        return NOISE, text + " (not below in every seed)"
    return verdict, text


def _direction(a: dict, b: dict) -> str:
    d = a["success_rate"] - b["success_rate"]
    return f"difference {100 * d:+.1f} points"


def combine(verdicts: list[str]) -> str:
    if not verdicts or NOT_RUN in verdicts:
        return NOT_RUN
    if FAILS in verdicts:
        return FAILS
    return HOLDS if all(v == HOLDS for v in verdicts) else NOISE


def _pair(key, claim, rows, a: list[str], b: list[str], a_label, b_label) -> Verdict:
    if not all(rows.get(r) is not None and rows[r].ran for r in a + b):
        missing = [r for r in a + b if rows.get(r) is None or not rows[r].ran]
        return Verdict(key, claim, NOT_RUN, f"rows not run: {', '.join(missing)}", CLAIMS[key])
    sa, sb = pooled([rows[r].overall for r in a]), pooled([rows[r].overall for r in b])
    v, seeds = across_seeds(beats(sa, sb), rows, a, b)
    return Verdict(key, claim, v, f"{a_label} {rate_ci(sa)} vs {b_label} {rate_ci(sb)}; {_direction(sa, sb)}{seeds}",
                   CLAIMS[key])


def full_best(rows: dict[str, Row], candidates: list[str]) -> Verdict:
    key, claim = "full_best", "the full model is the best row"
    others = [r for r in candidates if r != "fawam" and rows.get(r) is not None and rows[r].ran]
    if rows.get("fawam") is None or not rows["fawam"].ran or not others:
        return Verdict(key, claim, NOT_RUN, "FAWAM or every other row not run", CLAIMS[key])
    best = max(others, key=lambda r: rows[r].overall["success_rate"])
    f, b = rows["fawam"].overall, rows[best].overall
    v, seeds = across_seeds(beats(f, b), rows, ["fawam"], [best])
    return Verdict(key, claim, v, f"FAWAM {rate_ci(f)} vs the best other row ({rows[best].label}) "
                   f"{rate_ci(b)}; {_direction(f, b)}{seeds}", CLAIMS[key])


def tau_near_best(rows: dict[str, Row], tau_tasks) -> Verdict:
    """Per task: does not hold if some tau's interval is entirely above tau = 0.8's; holds if 0.8
    has the highest rate (ties count) and its interval is entirely above the worst tau's (the
    sweep separates something); within noise otherwise."""
    key, claim = "tau_near_best", "tau = 0.8 is at or near the best threshold"
    verdicts, parts = [], []
    for task in tau_tasks:
        stats = {t: rows[tau_row(t)].per_task.get(task) for t in TAU_SWEEP
                 if rows.get(tau_row(t)) is not None and rows[tau_row(t)].per_task.get(task)}
        if HEADLINE_TAU not in stats or len(stats) < 2:
            verdicts.append(NOT_RUN)
            parts.append(f"{task}: not run")
            continue
        head = stats[HEADLINE_TAU]
        rates = {t: s["success_rate"] for t, s in stats.items()}
        worst = min(rates, key=rates.get)
        if any(beats(s, head) == HOLDS for s in stats.values()):
            v = FAILS
        elif rates[HEADLINE_TAU] >= max(rates.values()) and beats(head, stats[worst]) == HOLDS:
            v = HOLDS
        else:
            v = NOISE
        verdicts.append(v)
        parts.append(f"{task}: " + ", ".join(f"{t:g}: {s['successes']}/{s['episodes']}" for t, s in stats.items())
                     + f" ({v})")
    if not tau_tasks:
        verdicts, parts = [NOT_RUN], ["no tau task among this run's tasks"]
    return Verdict(key, claim, combine(verdicts), "; ".join(parts), CLAIMS[key])


def faster(a: Row, b: Row) -> tuple[str, str]:
    """Does row a complete faster than row b? (verdict, numbers) by the module's time rule."""
    diffs, variances, used = [], [], []
    for task in a.tasks:
        ta, tb = a.times_s.get(task, []), b.times_s.get(task, [])
        if len(ta) < 2 or len(tb) < 2:
            continue
        (ma, sa), (mb, sb) = mean_sd(ta), mean_sd(tb)
        diffs.append(mb - ma)
        variances.append(sa ** 2 / len(ta) + sb ** 2 / len(tb))
        used.append(task)
    if not diffs:
        return NOT_RUN, f"vs {b.label}: no task with two successes each"
    d = sum(diffs) / len(diffs)
    half = Z_95 * math.sqrt(sum(variances)) / len(diffs)
    v = HOLDS if d - half > 0 else FAILS if d + half < 0 else NOISE
    return v, f"vs {b.label}: {d:+.1f} s [{d - half:+.1f}, {d + half:+.1f}] over {len(used)} task(s)"


def full_fastest(rows: dict[str, Row], ablated: list[str]) -> Verdict:
    key, claim = "full_fastest", "the full model completes fastest"
    if rows.get("fawam") is None or not rows["fawam"].ran:
        return Verdict(key, claim, NOT_RUN, "FAWAM not run", CLAIMS[key])
    results = [faster(rows["fawam"], rows[r]) for r in ablated if rows.get(r) is not None and rows[r].ran]
    verdicts = [v for v, _ in results if v != NOT_RUN] or [NOT_RUN]
    text = "; ".join(t for _, t in results) or "no ablated row run"
    return Verdict(key, claim, combine(verdicts), f"time saved by FAWAM (s, 95%): {text}", CLAIMS[key])


def evaluate_claims(rows: dict[str, Row], tau_tasks=()) -> list[Verdict]:
    """The seven claims over the rows by name (fawam.reproduce.plan's row names)."""
    candidates = ["pi05", "ge_act", "forcevla", "tavla", "fawam_base", "obs_only", "res_only"]
    return [
        _pair("force_beats_vision", "force-aware baselines beat vision-only ones", rows, ["forcevla", "tavla"],
              ["pi05", "ge_act"], "ForceVLA + TA-VLA (pooled)", "pi0.5 + GE-Act (pooled)"),
        _pair("obs_lt_obs_pre", "Obs < Obs+Pre (wrench prediction adds to force observation)", rows,
              ["fawam_base"], ["obs_only"], "Obs+Pre", "Obs"),
        _pair("res_lt_full", "Res only < full model", rows, ["fawam"], ["res_only"], "full", "Res"),
        full_best(rows, candidates),
        _pair("correction_recovers", "the corrector recovers perturbations", rows, ["fawam_perturb"],
              ["fawam_base_perturb"], "with corrector", "without"),
        tau_near_best(rows, tau_tasks),
        full_fastest(rows, ["ge_act", "obs_only", "fawam_base", "res_only"]),
    ]
