"""Recovery under the paper's perturbations (issue 4 "Recovery", paper Table 3): a chunk policy with
the trained residual corrector vs without it, on perturbed episodes of held-out seeds.

The base policy is the scripted chunk policy (`scripted:noisy` by default: the expert open loop
from a camera-grade geometry estimate) until a trained world action model exists (give a
FawamPolicy checkpoint with --policy then). The corrector runs in fawam.collect_interventions'
simple 30 Hz loop at 10 Hz (--corrector-hz), tau = 0.8: no inference latency, no safety layer
(fawam.runtime replaces this loop when it lands). The simulated operator on the same seeds is
printed as a reference (what the corrector was trained to imitate).

Paper (5 real trials each): with correction 3/5, 5/5, 4/5, 4/5; without 0/5, 2/5, 0/5, 1/5.

    python benchmarks/bench_recovery.py --corrector runs/corrector/residual/final --episodes 10
"""

from __future__ import annotations

import argparse
import collections
import json
import time

from fawam.collect_interventions import make_policy, run_chunk_episode
from fawam.models.residual import Corrector
from fawam.presets import EVAL_FIRST_SEED
from fawam.sim import TASK_NAMES, make_env
from fawam.sim.operator import InterventionOperator, operator_seed

PAPER = {"erase_whiteboard": ("3/5", "0/5"), "peel_cucumber": ("5/5", "2/5"), "pivot_box": ("4/5", "0/5"),
         "wipe_vase": ("4/5", "1/5")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--corrector", required=True, help="a corrector checkpoint (fawam train --stage residual)")
    p.add_argument("--policy", default="scripted:noisy")
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=EVAL_FIRST_SEED)
    p.add_argument("--tau", type=float, default=0.8)
    p.add_argument("--corrector-hz", type=int, default=10, choices=(10, 15, 30))
    p.add_argument("--no-perturbation", action="store_true", help="nominal episodes instead")
    p.add_argument("--no-operator", action="store_true", help="skip the operator reference")
    p.add_argument("--json", help="write per-episode records here")
    args = p.parse_args()
    corrector = Corrector.from_pretrained(args.corrector)
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    every = 30 // args.corrector_hz
    out = {"command": "python benchmarks/bench_recovery.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v not in (None, False) and k != "json"),
        "seeds": seeds, "results": {}}
    for task in args.tasks:
        env = make_env(task, render=args.policy != "scripted" and not args.policy.startswith("scripted"),
                       perturbation=not args.no_perturbation)
        t0 = time.perf_counter()
        recs = []
        for seed in seeds:
            base = run_chunk_episode(env, make_policy(args.policy, env, seed), seed)
            corr = run_chunk_episode(env, make_policy(args.policy, env, seed), seed, corrector=corrector, tau=args.tau,
                                     corrector_every=every)
            rec = {"seed": seed, "base": base["success"], "base_failure": base["failure_reason"],
                   "corrector": corr["success"], "corrector_failure": corr["failure_reason"],
                   "gate_on_fraction": sum(c["gate"] > args.tau for c in corr["corrector_calls"])
                   / max(1, len(corr["corrector_calls"]))}
            if not args.no_operator:
                op = InterventionOperator(env, seed=operator_seed(seed))
                o = run_chunk_episode(env, make_policy(args.policy, env, seed), seed, operator=op)
                rec.update(operator=o["success"], operator_failure=o["failure_reason"])
            recs.append(rec)
        n = len(recs)
        b, c = sum(r["base"] for r in recs), sum(r["corrector"] for r in recs)
        fails = collections.Counter(r["corrector_failure"] for r in recs if not r["corrector"])
        line = (f"{task:17s} without correction {b}/{n}, with the corrector {c}/{n}"
                + (f", operator {sum(r['operator'] for r in recs)}/{n}" if not args.no_operator else "")
                + f"; recovered {sum(r['corrector'] and not r['base'] for r in recs)}, broke "
                f"{sum(r['base'] and not r['corrector'] for r in recs)}; corrector failures {dict(fails)}; "
                f"paper {PAPER[task][0]} vs {PAPER[task][1]} [{time.perf_counter() - t0:.0f} s]")
        print(line, flush=True)
        out["results"][task] = recs
        env.close()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
