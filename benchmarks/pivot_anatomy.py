"""Where a chunk policy's Pivot Box episodes fail: on the box top, or at its end face. The first is
the base going the wrong way (the finger came down on the box instead of in front of its face,
and pushed along the top), the second an error of force or place at the face (jammed: pushed too
hard or too low; slid over the corner). A force-guided corrector sees the wrench, the base chunk and the
wrist pose (fawam.models.residual), never the box: the second kind is what it can correct.

Per episode, from the true scene at every 30 Hz step (a command hook that records, and passes on
whatever an `--operator` in the loop sends): the finger's contacts, on the top (in contact, not in
front of the end face, the box still lying: fawam.sim.tasks.pivot_box), on the table in front of
the face (farther than AT_FACE_M from it: the demonstrator's height touch) or at the face; how far it
moved toward the stop while on the top; and the place of the last contact before the episode
ended. Failures are counted by that place.

    python benchmarks/pivot_anatomy.py --policy runs/reproduce_compact_v1/runs/action/final
    python benchmarks/pivot_anatomy.py --policy P --corrector runs/reproduce_compact_v1/runs/residual/final
    python benchmarks/pivot_anatomy.py --policy P --operator press --perturbation --json out.json
    python benchmarks/pivot_anatomy.py --labels runs/reproduce_compact_v1/data/interventions_action

`--labels STORE` runs nothing: it reads a store's Pivot intervention episodes and prints what the
operator taught where it held, by the true contact force then: the label's component along the
end face's normal while the box lies (world +x; < 0 presses deeper). A corrector that should
back off a jam needs labels > 0 at forces above the 17 N jam level.

Held-out seeds by default (fawam.presets.EVAL_FIRST_SEED, as `fawam eval`).
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

from fawam.policies.load import load_policy, policy_image_size
from fawam.presets import EVAL_FIRST_SEED
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim import make_env
from fawam.sim.operator import operator_seed
from fawam.sim.recovery import OPERATORS, make_operator
from fawam.sim.robot_io import SimRobot
from fawam.sim.tasks.pivot_box import BOX_HALF, FINGER_RADIUS_M
from fawam.suite import CONTACT_THRESHOLD_N

LYING_RAD = np.deg2rad(20.0)    # the box still lies: contact behind the face's plane is on its top


class ContactRecorder:
    """A command hook that records where the finger touches the box at every step; with `inner`
    (an operator) it sends what the operator sends."""

    def __init__(self, env, inner=None):
        self.env, self.inner = env, inner
        self.rows: list[tuple[float, str | None, float]] = []

    def reset(self, info: dict | None = None) -> None:
        self.rows = []
        if self.inner is not None:
            self.inner.reset(info)

    def on_command(self, command, state, step):
        out = None if self.inner is None else self.inner.on_command(command, state, step)
        e = self.env.unwrapped
        forces = np.asarray(state["period_contact_force_n"])
        touching = forces.size > 0 and float(forces.max()) >= CONTACT_THRESHOLD_N
        x = e.contact_gap()[0] + BOX_HALF[0] + FINGER_RADIUS_M     # the finger centre along the box, from its centre
        place = None
        if touching:      # the table in front of the face: the demonstrator's touch (fawam.sim.tasks.pivot_box)
            lying = e.box_angle() < LYING_RAD
            place = "table" if lying and e._finger_before_face() and not e._finger_at_face() else (
                "top" if lying and not e._finger_before_face() else "face")
        self.rows.append((float(e.t_s), place, x))
        return out


def episode(env, policy, seed: int, corrector=None, operator: str | None = None) -> dict:
    op = None if operator is None else make_operator(operator, env, seed=operator_seed(seed))
    rec = ContactRecorder(env, op)
    with ControlLoop(SimRobot(env), policy, corrector, RuntimeConfig(), hook=rec) as loop:
        status = loop.run(seed=seed).summary["status"]
    touches = [(p, x) for _, p, x in rec.rows if p is not None]
    top = [x for p, x in touches if p == "top"]
    face = [x for p, x in touches if p == "face"]
    # On the top, the finger pushed toward the stop (-x of the box) from where it first touched it.
    drag_mm = 1000.0 * max(0.0, top[0] - min(top)) if top else 0.0
    return {"seed": seed, "success": bool(status["success"]), "failure_reason": status["failure_reason"],
            "first_contact": touches[0][0] if touches else None, "last_contact": touches[-1][0] if touches else None,
            # where along the box (its frame, mm from its centre; the end face's plane at +60) the finger first touched it
            "first_contact_x_mm": 1000.0 * touches[0][1] if touches else None,
            "top_s": len(top) / 30.0, "face_s": len(face) / 30.0, "table_s": (len(touches) - len(top) - len(face)) / 30.0,
            "top_drag_mm": drag_mm,
            "took_over": None if op is None else len(op.interventions)}


FORCE_BINS_N = (0.0, 1.0, 8.0, 12.0, 15.0, 17.0, np.inf)


def label_table(root: str) -> list[dict]:
    """Per force bin: how many gated Pivot frames, and the median and quartiles of their label along
    world x (mm). The force is the true contact force at the last 120 Hz tick before each frame."""
    from fawam.data.store import EpisodeStore, load_episode

    store, res, force = EpisodeStore(root), [], []
    for i in sorted(store.completed_indices("pivot_box")):
        ep = load_episode(store.path("pivot_box", i), images=False)
        fr, w = ep.frames, ep.wrench
        at = np.clip(np.searchsorted(w["t_s"], fr["t_s"], side="right") - 1, 0, len(w["t_s"]) - 1)
        held = np.asarray(fr["gate"]) > 0
        res.append(1000.0 * np.asarray(fr["residual"])[held, 0])
        force.append(np.asarray(w["contact_force_n"])[at][held])
    res, force = np.concatenate(res), np.concatenate(force)
    rows = []
    for lo, hi in zip(FORCE_BINS_N[:-1], FORCE_BINS_N[1:]):
        x = res[(force >= lo) & (force < hi)]
        q = np.percentile(x, [25, 50, 75]) if x.size else [np.nan] * 3
        rows.append({"force_n": [lo, hi], "frames": int(x.size), "q25_mm": float(q[0]), "median_mm": float(q[1]),
                     "q75_mm": float(q[2])})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", help="a chunk policy: checkpoint directory or scripted:<mode>")
    p.add_argument("--labels", metavar="STORE", help="print the operator's labels by force from an intervention store")
    p.add_argument("--corrector", help="a corrector checkpoint in the loop (fawam train --stage residual)")
    p.add_argument("--operator", choices=OPERATORS, help="a simulated operator in the loop")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=EVAL_FIRST_SEED)
    p.add_argument("--perturbation", action="store_true")
    p.add_argument("--json", help="write the per-episode records here")
    args = p.parse_args()
    if args.labels:
        print(f"{'force N':>10} {'frames':>6}  label along +x, mm: {'q25':>6} {'median':>6} {'q75':>6}")
        for r in label_table(args.labels):
            lo, hi = r["force_n"]
            print(f"{lo:4.0f}-{hi:<5.0f} {r['frames']:6d}  {'':20}{r['q25_mm']:6.1f} {r['median_mm']:6.1f} {r['q75_mm']:6.1f}")
        return
    if not args.policy:
        p.error("--policy is required (or --labels STORE)")
    size = policy_image_size(args.policy)
    kw = {} if size is None else {"image_width": int(size[0]), "image_height": int(size[1])}
    env = make_env("pivot_box", render=size is not None, perturbation=args.perturbation, **kw)
    policy = load_policy(args.policy, env)
    corrector = None
    if args.corrector:
        from fawam.policies.residual_corrector import LearnedCorrector

        corrector = LearnedCorrector.from_pretrained(args.corrector)
    recs = [episode(env, policy, s, corrector, args.operator) for s in range(args.first_seed, args.first_seed + args.episodes)]
    print(f"{'seed':>8} {'ok':5} {'failure':12} {'first':5} {'last':5} {'top s':>5} {'table s':>7} {'face s':>6} {'drag mm':>7}")
    for r in recs:
        print(f"{r['seed']:>8} {r['success']!s:5} {str(r['failure_reason']):12} {str(r['first_contact']):5} "
              f"{str(r['last_contact']):5} {r['top_s']:5.1f} {r['table_s']:7.1f} {r['face_s']:6.1f} {r['top_drag_mm']:7.0f}")
    fails = [r for r in recs if not r["success"]]
    by_place = collections.Counter(str(r["last_contact"]) for r in fails)
    reasons = {k: dict(collections.Counter(r["failure_reason"] for r in fails if str(r["last_contact"]) == k)) for k in by_place}
    never = sum(r["face_s"] == 0 for r in fails)
    xs = [r["first_contact_x_mm"] for r in recs if r["first_contact_x_mm"] is not None]
    if xs:
        print(f"first contact along the box (mm from its centre, the face at +60): median {np.median(xs):.0f}, "
              f"10-90 % {np.percentile(xs, 10):.0f} to {np.percentile(xs, 90):.0f}")
    print(f"successes {len(recs) - len(fails)}/{len(recs)}; failures by the last contact's place: "
          + ", ".join(f"{k} {v} {reasons[k]}" for k, v in by_place.most_common())
          + f"; never at the face {never}; pushed along the top > 10 mm {sum(r['top_drag_mm'] > 10 for r in fails)}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "episodes": recs}, f, indent=1)


if __name__ == "__main__":
    main()
