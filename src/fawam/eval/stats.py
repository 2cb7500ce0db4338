"""Success rates with their 95% Wilson score interval, per task and over all episodes.

The Wilson interval (Wilson 1927) is used instead of the normal approximation because it stays
inside [0, 1] and is not degenerate at 0/n or n/n, the cases a 20-trial evaluation meets most:
0/20 gives [0, 0.161] and 20/20 gives [0.839, 1], where the normal approximation gives [0, 0].
"""

from __future__ import annotations

import math
from collections import Counter

Z_95 = 1.959963984540054   # the standard normal's 97.5% quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion successes / n."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, got {successes} / {n}")
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def success_stats(records: list[dict]) -> dict:
    """n, successes, rate, its 95% Wilson interval, failures by reason and the mean time to
    success of a set of episode records."""
    n = len(records)
    k = sum(bool(r["success"]) for r in records)
    lo, hi = wilson_interval(k, n)
    times = [r["time_to_success_s"] for r in records if r["success"]]
    fails = Counter(r["failure_reason"] or "unknown" for r in records if not r["success"])
    return {"episodes": n, "successes": k, "success_rate": k / n, "wilson_95": [lo, hi],
            "failures": dict(sorted(fails.items())),
            "mean_time_to_success_s": sum(times) / len(times) if times else None}


def success_table(records: list[dict], tasks) -> tuple[dict, dict]:
    """(per task stats, overall stats); the overall rate pools every episode of every task."""
    per_task = {t: success_stats([r for r in records if r["task"] == t]) for t in tasks}
    return per_task, success_stats(records)


def format_table(info: dict) -> str:
    """The success table of an eval_info.json, one line per task and one for all."""
    rows = [*info["tasks"].items(), ("overall", info["overall"])]
    lines = [f"{'task':17s} {'success':>9s} {'rate':>6s}  95% Wilson    failures"]
    for name, s in rows:
        lo, hi = s["wilson_95"]
        fails = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "-"
        lines.append(f"{name:17s} {s['successes']:>4d}/{s['episodes']:<4d} {s['success_rate']:6.2f}  "
                     f"[{lo:.3f}, {hi:.3f}]  {fails}")
    return "\n".join(lines)
