"""Recovery under the paper's perturbations, in the real runtime (issue 4, paper Table 3).

The base policy runs through `fawam.runtime.ControlLoop` (120 Hz wrench, 10 Hz corrector, a
chunk per second, the safety layer) on perturbed episodes, once with no corrector and once with
the trained corrector (gate tau = 0.8). Evaluation seeds start at 1,000,000.

    python benchmarks/bench_recovery_runtime.py --corrector runs/corrector/residual/final --episodes 5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from fawam.policies.load import load_policy
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.presets import EVAL_FIRST_SEED
from fawam.runtime import ControlLoop, NullCorrector, RuntimeConfig
from fawam.sim import TASK_NAMES, make_env
from fawam.sim.robot_io import SimRobot


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--corrector", required=True)
    p.add_argument("--policy", default="scripted:noisy")
    p.add_argument("--tasks", nargs="+", default=list(TASK_NAMES), choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--tau", type=float, default=0.8)
    p.add_argument("--json")
    args = p.parse_args()
    learned = LearnedCorrector.from_pretrained(args.corrector)
    seeds = list(range(EVAL_FIRST_SEED, EVAL_FIRST_SEED + args.episodes))
    out = {"command": " ".join(sys.argv), "seeds": seeds, "tau": args.tau, "policy": args.policy,
           "git_commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
           "results": {}}
    for task in args.tasks:
        env = make_env(task, render=False, perturbation=True)
        rows = []
        for seed in seeds:
            row = {"seed": seed}
            for name, corr in (("without", NullCorrector()), ("with", learned)):
                policy = load_policy(args.policy, env)      # the loop resets it with the episode seed
                with ControlLoop(SimRobot(env), policy, corr, RuntimeConfig(tau=args.tau)) as loop:
                    s = loop.run(seed=seed).summary
                row[name] = bool(s["status"]["success"])
                row[f"{name}_failure"] = s["status"].get("failure_reason")
                row[f"{name}_gate_activations"] = s["corrector"].get("gate_activations")
            rows.append(row)
        env.close()
        out["results"][task] = rows
        w = sum(r["with"] for r in rows)
        wo = sum(r["without"] for r in rows)
        print(f"{task:17s} without corrector {wo}/{len(rows)}   with corrector {w}/{len(rows)}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
