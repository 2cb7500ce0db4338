"""What the simulated intervention operator achieves: the scripted chunk policy alone vs the same
policy with the operator in the loop, seed for seed (issue 4: the operator must turn the base
policy's failures into successes more often than not). Also the share of frames it corrects and
its reaction delays. Both run through the runtime loop, as intervention collection does
(fawam.collect.interventions): the operator is its command hook.

    python benchmarks/bench_operator.py --episodes 10                       # seeds 500000..500009
    python benchmarks/bench_operator.py --episodes 10 --first-seed 600000 --perturbation
    python benchmarks/bench_operator.py --policy runs/small/action/final --tasks pivot_box --episodes 20
    python benchmarks/bench_operator.py --policy scripted:privileged --operator recovery --episodes 20

`--operator recovery` (the default of intervention collection, fawam.sim.recovery) or `press`
(the gentle press-along-the-normal operator, fawam.sim.operator).
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

from fawam.presets import INTERVENTION_FIRST_SEED
from fawam.policies.load import load_policy, policy_image_size
from fawam.runtime import ControlLoop
from fawam.sim import TASK_NAMES, make_env
from fawam.sim.operator import operator_seed
from fawam.sim.recovery import OPERATORS, make_operator
from fawam.sim.robot_io import SimRobot


def rollout(env, policy, seed: int, operator=None) -> dict:
    with ControlLoop(SimRobot(env), policy, hook=operator) as loop:
        return loop.run(seed=seed).summary


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default="scripted:noisy")
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=INTERVENTION_FIRST_SEED)
    p.add_argument("--perturbation", action="store_true")
    p.add_argument("--operator", default="recovery", choices=OPERATORS)
    p.add_argument("--suite-version", default=None, help="v1 (default) or v0")
    p.add_argument("--json", help="write per-episode records here")
    args = p.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    out = {"args": vars(args), "seeds": seeds, "results": {}}
    total = collections.Counter()
    for task in args.tasks:
        size = policy_image_size(args.policy)      # a checkpoint reads images at its own size
        kw = {} if size is None else {"image_width": int(size[0]), "image_height": int(size[1])}
        if args.suite_version:
            kw["suite_version"] = args.suite_version
        env = make_env(task, render=size is not None, perturbation=args.perturbation, **kw)
        policy = load_policy(args.policy, env)
        t0 = time.perf_counter()
        recs = []
        for seed in seeds:
            base = rollout(env, policy, seed)["status"]
            op = make_operator(args.operator, env, seed=operator_seed(seed))
            s = rollout(env, policy, seed, op)
            w = s["status"]
            recs.append({"seed": seed, "base": base["success"], "base_failure": base["failure_reason"],
                         "operator": w["success"], "operator_failure": w["failure_reason"],
                         "interventions": len(op.interventions),
                         "corrected_fraction": s["hook"]["replaced"] / max(1, s["hook"]["calls"]),
                         "delays_s": [iv["delay_s"] for iv in op.interventions],
                         "kinds": [iv["kind"] for iv in op.interventions]})
        fails = [r for r in recs if not r["base"]]
        conv = sum(r["operator"] for r in fails)
        broke = sum(r["base"] and not r["operator"] for r in recs)
        total.update(failures=len(fails), converted=conv, broke=broke)
        delays = [d for r in recs for d in r["delays_s"]]
        print(f"{task:17s} base {sum(r['base'] for r in recs)}/{len(recs)}, with the operator "
              f"{sum(r['operator'] for r in recs)}/{len(recs)}: base failures turned into successes {conv}/{len(fails)}, "
              f"base successes lost {broke}; frames corrected {np.mean([r['corrected_fraction'] for r in recs]):.0%}; "
              f"reaction delay {np.min(delays) if delays else 0:.3f}-{np.max(delays) if delays else 0:.3f} s; "
              f"operator failures {dict(collections.Counter(r['operator_failure'] for r in recs if not r['operator']))} "
              f"[{time.perf_counter() - t0:.0f} s]", flush=True)
        out["results"][task] = recs
    print(f"all tasks: base failures turned into successes {total['converted']}/{total['failures']}, "
          f"base successes lost {total['broke']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
