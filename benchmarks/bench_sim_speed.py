"""Simulation speed per core: simulated seconds per wall second (real-time factor).

Targets (issue 2): simulation + control without rendering >= 25x real time; with the three
cameras rendering at 30 Hz >= 8x. One process, the scripted expert in the loop.

    python benchmarks/bench_sim_speed.py --episodes 5
"""

from __future__ import annotations

import argparse
import statistics
import time

from fawam.sim import TASK_NAMES, make_env, make_expert
from fawam.sim.rollout import run_expert_episode


def rtf(task: str, render: bool, seeds) -> list[float]:
    env = make_env(task, render=render)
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
    args = p.parse_args()
    seeds = range(args.episodes)
    print(f"{'task':17s} {'no render (x real time)':>24s} {'3 cameras 30 Hz':>18s}")
    for task in args.tasks:
        a = statistics.median(rtf(task, False, seeds))
        b = statistics.median(rtf(task, True, seeds))
        print(f"{task:17s} {a:21.1f}x {'ok' if a >= 25 else 'MISS'} {b:15.1f}x {'ok' if b >= 8 else 'MISS'}", flush=True)


if __name__ == "__main__":
    main()
