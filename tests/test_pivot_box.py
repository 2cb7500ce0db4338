"""Pivot Box: the success and failure rules on constructed pushes (an open-loop expert whose
geometry estimate is off by a known amount, instead of by a random one)."""

import numpy as np

from fawam.sim.experts import ExpertConfig
from fawam.sim.rollout import run_expert_episode
from fawam.sim.tasks.pivot_box import PivotBoxEnv, PivotBoxExpert


class OffsetExpert(PivotBoxExpert):
    """The open-loop expert with the stop (pivot edge) estimated `dx_m` off along x."""

    dx_m = 0.0

    def estimate(self, geo):
        est = dict(geo)
        est["stop_x_m"] = geo["stop_x_m"] + self.dx_m
        return est


def run(dx_m: float) -> dict:
    env = PivotBoxEnv(render=False)
    expert = OffsetExpert(env, ExpertConfig(mode="noisy"), seed=0)
    expert.dx_m = dx_m
    return run_expert_episode(env, expert, seed=2)


def test_exact_geometry_open_loop_pivots_the_box_upright():
    info = run(0.0)
    assert info["success"] and info["failure_reason"] is None


def test_pushing_past_the_pivot_edge_estimate_jams():
    info = run(-0.008)  # the finger aims 8 mm deeper than the face: the push force builds up
    assert not info["success"] and info["failure_reason"] in ("jammed", "over_force")


def test_aiming_short_of_the_face_loses_the_box():
    info = run(+0.035)  # short by more than the 15 N push depth (25 mm): it slides off, the box falls back
    assert not info["success"] and info["failure_reason"] in ("lost_contact", "toppled")


def test_box_upright_rule_reads_the_box_angle():
    env = PivotBoxEnv(render=False)
    env.reset(seed=0)
    assert abs(env.box_angle()) < np.deg2rad(5)  # lying flat at the start
    assert env.task_status() == (False, None)
