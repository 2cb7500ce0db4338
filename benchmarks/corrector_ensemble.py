"""Correctors trained apart (another training seed, the same interventions), each alone and as an
ensemble that averages their residual rows and gates, seed for seed on held-out episodes: is the
closed-loop spread between training seeds variance that averaging removes?

    python benchmarks/corrector_ensemble.py --correctors R/s0/final R/s1/final R/s2/final --episodes 100
    python benchmarks/corrector_ensemble.py --policy runs/x/action/final --correctors A B C --task pivot_box

Each corrector runs in the deployment loop (the runtime's defaults, the corrector at `--hz`),
on the base `--policy` (default the 1 Hz `scripted:privileged` chunks). Prints successes of each
member, their mean, and the ensemble's, with 95 % Wilson intervals. Held-out seeds by default
(fawam.presets.EVAL_FIRST_SEED, as `fawam eval`).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fawam.eval.stats import wilson_interval
from fawam.policies.load import load_policy, policy_image_size
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.presets import EVAL_FIRST_SEED
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim import TASK_NAMES, make_env
from fawam.sim.robot_io import SimRobot


class MeanCorrector:
    """The runtime's Corrector protocol over several correctors: the mean residual rows and gate."""

    def __init__(self, members: list):
        self.members = members

    def reset(self) -> None:
        for m in self.members:
            m.reset()

    def step(self, inputs) -> tuple[np.ndarray, float]:
        outs = [m.step(inputs) for m in self.members]
        return np.mean([o[0] for o in outs], axis=0), float(np.mean([o[1] for o in outs]))


def successes(env, policy, corrector, seeds, hz: float) -> list[bool]:
    out = []
    for seed in seeds:
        with ControlLoop(SimRobot(env), policy, corrector, RuntimeConfig(corrector_hz=hz)) as loop:
            out.append(bool(loop.run(seed=seed).summary["status"]["success"]))
    return out


def line(name: str, ok: list[bool]) -> str:
    lo, hi = wilson_interval(sum(ok), len(ok))
    return f"{name:40} {sum(ok):4d}/{len(ok)}  [{lo:.2f}, {hi:.2f}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--correctors", nargs="+", required=True, help="corrector checkpoints (fawam train --stage residual)")
    p.add_argument("--policy", default="scripted:privileged")
    p.add_argument("--task", default="pivot_box", choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=EVAL_FIRST_SEED)
    p.add_argument("--perturbation", action="store_true")
    p.add_argument("--hz", type=float, default=RuntimeConfig.corrector_hz)
    p.add_argument("--json", help="write the per-episode outcomes here")
    args = p.parse_args()
    if len(args.correctors) < 2:
        p.error("an ensemble needs at least two --correctors")
    size = policy_image_size(args.policy)
    kw = {} if size is None else {"image_width": int(size[0]), "image_height": int(size[1])}
    env = make_env(args.task, render=size is not None, perturbation=args.perturbation, **kw)
    policy = load_policy(args.policy, env)
    members = [LearnedCorrector.from_pretrained(c) for c in args.correctors]
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    runs = {c: successes(env, policy, m, seeds, args.hz) for c, m in zip(args.correctors, members)}
    runs["ensemble"] = successes(env, policy, MeanCorrector(members), seeds, args.hz)
    for name, ok in runs.items():
        print(line(name, ok))
    alone = [sum(runs[c]) for c in args.correctors]
    print(f"members alone: mean {np.mean(alone):.1f}, range {min(alone)}-{max(alone)} of {args.episodes}; "
          f"ensemble {sum(runs['ensemble'])}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "seeds": list(seeds), "success": runs}, f, indent=1)


if __name__ == "__main__":
    main()
