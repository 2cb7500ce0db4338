"""Pivot Box: the success and failure rules on constructed pushes (an open-loop expert whose
geometry estimate is off by a known amount, instead of by a random one). Open loop needs the
ideal impedance of suite v0: on the v1 arm exact geometry without force feedback is not enough
(benchmarks/bench_contact_gap.py), which is the point of v1."""

import numpy as np

from fawam.sim.experts import ExpertConfig
from fawam.sim.operator import InterventionOperator
from fawam.sim.rollout import expert_seed, run_expert_episode
from fawam.sim.tasks.pivot_box import FINGER_DROP_M, FINGER_RADIUS_M, PivotBoxEnv, PivotBoxExpert


class OffsetExpert(PivotBoxExpert):
    """The open-loop expert with the stop (pivot edge) estimated `dx_m` off along x."""

    dx_m = 0.0

    def estimate(self, geo):
        est = dict(geo)
        est["stop_x_m"] = geo["stop_x_m"] + self.dx_m
        return est


def run(dx_m: float) -> dict:
    env = PivotBoxEnv(render=False, suite_version="v0")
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
    env = PivotBoxEnv(render=False, suite_version="v0")
    env.reset(seed=0)
    assert abs(env.box_angle()) < np.deg2rad(5)  # lying flat at the start
    assert env.task_status() == (False, None)


def test_the_operator_sees_nothing_abnormal_along_the_privileged_experts_episode():
    # The expert touches the table (in front of the end face, below it) before it pushes the face,
    # and eases its push past ~48 degrees: neither is abnormal contact, so a simulated
    # operator watching a nominal episode never holds an abnormal reading longer than its
    # shortest reaction time (0.2 s).
    env = PivotBoxEnv(render=False, suite_version="v0")
    op = InterventionOperator(env, seed=1)
    spans, run_s, bands = [], 0.0, set()

    def on_step(obs, action, info):
        nonlocal run_s
        if action is None:
            return
        bands.add(env.force_band_n[0])
        kind = op.abnormal(float(env._last["contact_force_n"][-1]))
        run_s = run_s + env.dt_s if kind else 0.0
        if run_s > 0.2:
            spans.append((kind, round(env.t_s, 2)))

    expert = PivotBoxExpert(env, ExpertConfig(mode="privileged"), seed=expert_seed(500007))
    info = run_expert_episode(env, expert, seed=500007, on_step=on_step)
    assert info["success"]
    assert not spans, spans
    assert {0.0, 5.0, 2.0} <= bands        # over the box: none wanted; on the face: 5 N, easing: 2 N


def test_the_force_feedback_expert_finds_the_height_on_the_table_in_front_of_the_face():
    # Its first contact is the table ahead of the end face, not the box top (on the way to the face:
    # bases trained on a box-top touch went on along the top, docs/results/pivot_anatomy), and the
    # push then starts at the contact height above the table it felt.
    env = PivotBoxEnv(render=False)
    expert = PivotBoxExpert(env, ExpertConfig(mode="privileged"), seed=expert_seed(500007))
    first, op = {}, InterventionOperator(env, seed=1)

    def on_step(obs, action, info):
        if action is not None and not first and env._last["contact_force_n"][-1] > 1.0:
            first.update(tool=env.tool_pose()[:3].copy(), box=env.geometry()["box_pos"].copy(), phase=expert.phase,
                         band=env.force_band_n, place=env.contact_place_error()[0], kind=op.abnormal(3.0))

    info = run_expert_episode(env, expert, seed=500007, on_step=on_step)
    geo = env.geometry()
    face_x = first["box"][0] + geo["box_half"][0]
    finger_z = first["tool"][2] - FINGER_DROP_M - FINGER_RADIUS_M
    assert first["phase"] == "touch"
    assert first["tool"][0] > face_x + FINGER_RADIUS_M + 0.02      # in front of the face, clear of it
    assert abs(finger_z - geo["table_z_m"]) < 0.01                # on the table
    # A touch there is not a push on the face: no push wanted, no place judged, nothing abnormal.
    assert first["band"][0] == 0.0 and first["place"] == 0.0 and first["kind"] is None
    assert info["success"], info["failure_reason"]
