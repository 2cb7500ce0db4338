"""Where a learned corrector departs from its teacher. The base policy and the corrector run in the
deployment loop; beside them, never applied, the task's privileged force-feedback expert that the
recovering operator (fawam.sim.recovery) would drive, resumed from the state the moment the
corrector's gate first opens and then stepped on the true state. Per episode: the outcome, when
the gate opened and the contact then (gap to the surface, place error, force), and how far the
command sent was from the expert's over the next `--window-s` (median and max, mm; the mean
height difference).

    python benchmarks/corrector_shadow.py --corrector runs/scripted_corrector/residual_r1/final
    python benchmarks/corrector_shadow.py --corrector CKPT --task peel_cucumber --perturbation --json out.json

Held-out seeds by default (fawam.presets.EVAL_FIRST_SEED, as `fawam eval`).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fawam.policies.load import load_policy, policy_image_size
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.presets import EVAL_FIRST_SEED
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim import TASK_NAMES, make_env, make_expert
from fawam.sim.robot_io import SimRobot


class Shadow:
    """A command hook that changes nothing: it records, per 30 Hz step, the command about to be
    sent, the base's, and what the resumed expert would send."""

    def __init__(self, env):
        self.env = env
        self.reset()

    def reset(self) -> None:
        self.expert, self.rows = None, []

    def on_command(self, command, state, step):
        if command is None or step.base is None:
            return None
        e = self.env.unwrapped
        sent, base = np.asarray(command, np.float64), np.asarray(step.base, np.float64)
        on = not np.array_equal(sent, base)          # a fired gate's residual is in the command
        if on and self.expert is None:
            self.expert = make_expert(e.task_name, self.env, mode="privileged")
            self.expert.resume(e.state_observation())
        expert = None if self.expert is None else np.asarray(self.expert.act(e.state_observation()), np.float64)
        forces = np.asarray(state["period_contact_force_n"])
        self.rows.append({"t_s": float(e.t_s), "on": on, "sent": sent[:3], "expert": expert,
                          "gap_m": float(e.contact_gap()[0]), "place_m": float(e.contact_place_error()[0]),
                          "force_n": float(forces[-1]) if forces.size else 0.0,
                          "phase": getattr(self.expert, "phase", None)})
        return None


def episode(env, policy, corrector, seed: int, window_s: float) -> dict:
    shadow = Shadow(env)
    with ControlLoop(SimRobot(env), policy, corrector, RuntimeConfig(), hook=shadow) as loop:
        status = loop.run(seed=seed).summary["status"]
    rec = {"seed": seed, "success": bool(status["success"]), "failure_reason": status["failure_reason"]}
    on = [r for r in shadow.rows if r["on"]]
    if not on:
        return {**rec, "gate_opened_s": None}
    first = on[0]
    near = [r for r in on if r["t_s"] <= first["t_s"] + window_s + 1e-9]
    diff = np.array([r["sent"] - r["expert"][:3] for r in near]) * 1000
    dist = np.linalg.norm(diff, axis=1)
    return {**rec, "gate_opened_s": first["t_s"], "gap_mm": first["gap_m"] * 1000, "place_mm": first["place_m"] * 1000,
            "force_n": first["force_n"], "expert_phase": first["phase"], "from_expert_median_mm": float(np.median(dist)),
            "from_expert_max_mm": float(dist.max()), "height_from_expert_mean_mm": float(diff[:, 2].mean()),
            "gate_open_fraction": len(on) / len(shadow.rows)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--corrector", required=True, help="a corrector checkpoint (fawam train --stage residual)")
    p.add_argument("--policy", default="scripted:privileged")
    p.add_argument("--task", default="pivot_box", choices=TASK_NAMES)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=EVAL_FIRST_SEED)
    p.add_argument("--perturbation", action="store_true")
    p.add_argument("--window-s", type=float, default=0.5)
    p.add_argument("--json", help="write the per-episode records here")
    args = p.parse_args()
    size = policy_image_size(args.policy)
    kw = {} if size is None else {"image_width": int(size[0]), "image_height": int(size[1])}
    env = make_env(args.task, render=size is not None, perturbation=args.perturbation, **kw)
    policy, corrector = load_policy(args.policy, env), LearnedCorrector.from_pretrained(args.corrector)
    recs = [episode(env, policy, corrector, s, args.window_s) for s in range(args.first_seed, args.first_seed + args.episodes)]
    print(f"{'seed':>8} {'ok':5} {'failure':12} {'gate at':>7} {'gap':>6} {'place':>6} {'F':>5} {'expert':13} "
          f"{'med':>6} {'max':>6} {'dz':>6}  (mm from the expert over {args.window_s} s)")
    for r in recs:
        if r["gate_opened_s"] is None:
            print(f"{r['seed']:>8} {r['success']!s:5} {str(r['failure_reason']):12} gate never opened")
            continue
        print(f"{r['seed']:>8} {r['success']!s:5} {str(r['failure_reason']):12} {r['gate_opened_s']:7.2f} "
              f"{r['gap_mm']:6.1f} {r['place_mm']:6.1f} {r['force_n']:5.1f} {str(r['expert_phase']):13} "
              f"{r['from_expert_median_mm']:6.1f} {r['from_expert_max_mm']:6.1f} {r['height_from_expert_mean_mm']:6.1f}")
    for ok in (True, False):
        sel = [r["from_expert_median_mm"] for r in recs if r["success"] == ok and r["gate_opened_s"] is not None]
        if sel:
            print(f"{'successes' if ok else 'failures':9}: {len(sel)}, median distance from the expert {np.median(sel):.1f} mm")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "episodes": recs}, f, indent=1)


if __name__ == "__main__":
    main()
