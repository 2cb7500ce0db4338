"""The report's PNG figures (matplotlib, Agg): success with Wilson whiskers (and each training
seed's rate) beside the paper's rates, execution times, the tau curve, a measured-vs-predicted
wrench trace with the corrector's gate, and failure reasons. Each function draws what has run and
returns None when nothing has.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fawam.reproduce.paper import EXECUTION_TIME_S, paper_overall
from fawam.reproduce.plan import HEADLINE_TAU

FORCE_CHANNELS = ("Fx", "Fy", "Fz")
COLORS = ("#1f77b4", "#2ca02c", "#d62728")


def _figure(w_in: float, h_in: float):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    return path


def success_bars(rows: dict, names: list[str], path: Path, title: str) -> Path | None:
    """Overall success per row with its 95% Wilson interval; the paper's rate as a black mark;
    a row of several training seeds also shows each seed's rate as a dot."""
    names = [n for n in names if n in rows and rows[n].ran]
    if not names:
        return None
    fig = _figure(max(4.0, 0.9 * len(names) + 1.5), 3.4)
    ax = fig.add_subplot()
    x = np.arange(len(names))
    rate = np.array([rows[n].overall["success_rate"] for n in names])
    ci = np.array([rows[n].overall["wilson_95"] for n in names])
    ax.bar(x, 100 * rate, color="#e88977", yerr=100 * np.abs(ci.T - rate), capsize=3, label="ours (95% Wilson)")
    per_seed = [(i, s["success_rate"]) for i, n in enumerate(names) if len(rows[n].by_seed) > 1
                for s in rows[n].by_seed.values()]
    if per_seed:
        ax.scatter([i + 0.22 for i, _ in per_seed], [100 * r for _, r in per_seed], s=9, color="#444", zorder=4,
                   label="one training seed")
    paper = [(i, paper_overall(n)) for i, n in enumerate(names) if paper_overall(n) is not None]
    if paper:
        ax.scatter([i for i, _ in paper], [100 * p for _, p in paper], marker="_", s=300, color="k", zorder=3,
                   label="paper")
    ax.set_xticks(x, [rows[n].label for n in names], rotation=30, ha="right", fontsize=7)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def time_bars(rows: dict, names: list[str], tasks, path: Path) -> Path | None:
    """Mean time to success per task and row (successful episodes only); the paper's as outlines."""
    names = [n for n in names if n in rows and rows[n].ran]
    if not names:
        return None
    fig = _figure(6.5, 3.2)
    ax = fig.add_subplot()
    width = 0.8 / len(names)
    for j, n in enumerate(names):
        means = [np.mean(rows[n].times_s.get(t) or [np.nan]) for t in tasks]
        xs = np.arange(len(tasks)) + (j - (len(names) - 1) / 2) * width
        ax.bar(xs, means, width, color=f"C{j}", label=rows[n].label)   # explicit: the outlines take no colour
        if n in EXECUTION_TIME_S:
            from fawam.suite import TASK_NAMES

            ax.bar(xs, [EXECUTION_TIME_S[n][TASK_NAMES.index(t)] for t in tasks], width, fill=False,
                   edgecolor="k", lw=0.6)
    ax.set_xticks(np.arange(len(tasks)), tasks, fontsize=7)
    ax.set_ylabel("mean time to success (s)")
    ax.set_title("execution time (bars: ours; outlines: paper)", fontsize=9)
    ax.legend(fontsize=6, ncol=3)
    return _save(fig, path)


def tau_curve(rows: dict, taus, row_of, tasks, path: Path) -> Path | None:
    """Success against the gate threshold on each tau task, with the Wilson band."""
    fig = _figure(4.5, 3.2)
    ax = fig.add_subplot()
    drawn = False
    for task in tasks:
        pts = [(t, rows[row_of(t)].per_task[task]) for t in taus
               if row_of(t) in rows and task in rows[row_of(t)].per_task]
        if not pts:
            continue
        t = np.array([p[0] for p in pts])
        r = np.array([p[1]["success_rate"] for p in pts])
        ci = np.array([p[1]["wilson_95"] for p in pts])
        ax.plot(t, 100 * r, marker="o", label=task)
        ax.fill_between(t, 100 * ci[:, 0], 100 * ci[:, 1], alpha=0.15)
        drawn = True
    if not drawn:
        return None
    ax.axvline(HEADLINE_TAU, color="k", ls=":", lw=0.8)
    ax.set_xlabel("gate threshold tau")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.set_title("success against tau (FAWAM with corrector)", fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)


def wrench_trace(arrays: Path, meta: dict, path: Path) -> Path | None:
    """Measured (filtered) force beside the decoder's predicted wrench, and the gate against tau."""
    if not Path(arrays).is_file():
        return None
    d = np.load(arrays)
    fig = _figure(7.0, 4.0)
    ax_f, ax_g = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    for c in range(3):
        ax_f.plot(d["t_s"], d["measured"][:, c], color=COLORS[c], lw=0.9, label=f"{FORCE_CHANNELS[c]} measured")
        ax_f.plot(d["t_s"], d["predicted"][:, c], color=COLORS[c], lw=0.8, ls="--",
                  label=f"{FORCE_CHANNELS[c]} predicted")
    ax_f.set_ylabel("force (N)")
    ax_f.legend(fontsize=6, ncol=3)
    r = meta.get("record", {})
    outcome = "success" if r.get("success") else f"failed ({r.get('failure_reason')})"
    ax_f.set_title(f"{meta.get('task')} seed {meta.get('seed')}, perturbed, FAWAM + corrector: {outcome}", fontsize=8)
    g = d["gates"]
    if len(g):
        ax_g.step(g[:, 0], g[:, 1], where="post", color="#9467bd", lw=1.0, label="gate")
    tau = meta.get("tau", HEADLINE_TAU)
    ax_g.axhline(tau, color="k", ls=":", lw=0.8, label=f"tau {tau:g}")
    corrected = d["corrected"].astype(bool)
    if corrected.any():
        ax_g.fill_between(d["t_s"], 0, 1, where=corrected, color="#ff7f0e", alpha=0.25, step="post",
                          label="residual applied")
    ax_g.set_ylim(-0.05, 1.05)
    ax_g.set_xlabel("time (s)")
    ax_g.set_ylabel("gate")
    ax_g.legend(fontsize=6, ncol=3)
    return _save(fig, path)


def failure_bars(rows: dict, names: list[str], path: Path) -> Path | None:
    """Failed episodes by reason, stacked, per row."""
    names = [n for n in names if n in rows and rows[n].ran]
    reasons = sorted({k for n in names for k in rows[n].failures})
    if not names:
        return None
    fig = _figure(max(4.0, 0.8 * len(names) + 1.5), 3.4)
    ax = fig.add_subplot()
    bottom = np.zeros(len(names))
    for reason in reasons:
        counts = np.array([rows[n].failures.get(reason, 0) for n in names], dtype=float)
        ax.bar(np.arange(len(names)), counts, bottom=bottom, label=reason)
        bottom += counts
    ax.set_xticks(np.arange(len(names)), [rows[n].label for n in names], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("failed episodes")
    ax.set_title("failure reasons" + ("" if reasons else " (no failures)"), fontsize=9)
    if reasons:
        ax.legend(fontsize=6)
    return _save(fig, path)
