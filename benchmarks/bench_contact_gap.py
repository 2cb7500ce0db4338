"""Contact matters: expert success with privileged geometry, with a noisy (camera-grade) geometry
estimate and no force feedback, and with that estimate plus force feedback.

Targets (issue 2): privileged >= 95%, noisy <= 50%, noisy_force >= 85%, per task, 50 seeded
episodes over the full variation range.

    python benchmarks/bench_contact_gap.py --episodes 50
"""

from __future__ import annotations

import argparse
import collections
import json
import time

from fawam.sim import TASK_NAMES
from fawam.sim.rollout import expert_success_rate

TARGETS = {"privileged": (">=", 0.95), "noisy": ("<=", 0.50), "noisy_force": (">=", 0.85)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--modes", nargs="+", default=list(TARGETS), choices=list(TARGETS))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--json", help="write the per-episode records here")
    args = p.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    results, ok_all = {}, True
    for task in args.tasks:
        for mode in args.modes:
            t0 = time.perf_counter()
            recs = expert_success_rate(task, mode, seeds)
            rate = sum(r["success"] for r in recs) / len(recs)
            op, target = TARGETS[mode]
            ok = rate >= target if op == ">=" else rate <= target
            ok_all &= ok
            reasons = collections.Counter(r["failure_reason"] for r in recs if not r["success"])
            print(f"{task:17s} {mode:12s} success {rate:6.1%} (target {op} {target:.0%}) "
                  f"{'ok  ' if ok else 'MISS'} failures {dict(reasons)} [{time.perf_counter() - t0:.0f} s]", flush=True)
            results[f"{task}/{mode}"] = recs
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seeds": list(seeds), "results": results}, f, indent=1)
    print("all targets met" if ok_all else "some targets missed")


if __name__ == "__main__":
    main()
