"""Simulation speed per core: simulated seconds per wall second (real-time factor).

Targets: suite v0 (issue 2) simulation + control without rendering >= 25x real time, with the
three cameras rendering at 30 Hz >= 8x; suite v1 (issue 19: the arm's torque controller runs in
Python at every 480 Hz physics step) >= 10x without rendering. One process, the scripted expert in
the loop.

    python benchmarks/bench_sim_speed.py --episodes 5 [--suite-version v0]
"""

from __future__ import annotations

import argparse
import statistics
import time

from fawam.sim import TASK_NAMES, make_env, make_expert
from fawam.sim.rollout import run_expert_episode


def rtf(task: str, render: bool, seeds, suite_version: str) -> list[float]:
    env = make_env(task, render=render, suite_version=suite_version)
    out = []
    for seed in seeds:
        expert = make_expert(task, env, seed=seed)
        t0 = time.perf_counter()
        info = run_expert_episode(env, expert, seed)
        out.append(info["t_s"] / (time.perf_counter() - t0))
    env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--suite-version", default="v1", choices=("v1", "v0"))
    args = p.parse_args()
    seeds = range(args.episodes)
    bare = 10 if args.suite_version == "v1" else 25
    print(f"suite {args.suite_version}\n{'task':17s} {'no render (x real time)':>24s} {'3 cameras 30 Hz':>18s}")
    for task in args.tasks:
        a = statistics.median(rtf(task, False, seeds, args.suite_version))
        b = statistics.median(rtf(task, True, seeds, args.suite_version))
        print(f"{task:17s} {a:21.1f}x {'ok' if a >= bare else 'MISS'} {b:15.1f}x {'ok' if b >= 8 else 'MISS'}",
              flush=True)


if __name__ == "__main__":
    main()
