"""Peel Cucumber: the peeling rule on constructed strokes (on suite v0, whose ideal impedance
tracks the constructed depths exactly; the rule is the same code in v1)."""

import numpy as np

from fawam.sim.tasks.peel_cucumber import TABLE_TOP, CUKE_RADIUS_M, TOOL_LEN_M, PeelCucumberEnv

LEVEL = {"variation": {"height_m": 0.0}}


def stroke(env, depth_m, speed_m_s, seconds):
    """Blade on the cucumber's top line at `depth_m` below it, moving along +x."""
    top_z = TABLE_TOP[2] + 2 * CUKE_RADIUS_M
    x0 = -0.095
    start, info = env.tool_pose(), None
    target = np.array([x0, 0.0, top_z + TOOL_LEN_M - depth_m, 0.0, 0.0, 0.0])
    for k in range(int(seconds * 30)):
        a = start + (target - start) * min(1.0, k / 30)
        if k > 40:
            a[0] = x0 + speed_m_s * (k - 40) / 30
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return info


def test_a_stroke_in_the_force_band_peels_the_strip():
    env = PeelCucumberEnv(render=False, suite_version="v0")
    env.reset(seed=0, options=LEVEL)
    info = stroke(env, depth_m=8.0 / env.press_stiffness_n_per_m, speed_m_s=0.04, seconds=8.0)
    assert info["success"] and info["progress"] == 1.0


def test_a_stroke_above_the_skin_peels_nothing():
    env = PeelCucumberEnv(render=False, suite_version="v0", time_limit_s=6.0)
    env.reset(seed=0, options=LEVEL)
    info = stroke(env, depth_m=-0.001, speed_m_s=0.04, seconds=7.0)
    assert info["progress"] == 0.0 and not info["success"]


def test_cutting_too_deep_jams_the_blade():
    env = PeelCucumberEnv(render=False, suite_version="v0")
    env.reset(seed=0, options=LEVEL)
    info = stroke(env, depth_m=24.0 / env.press_stiffness_n_per_m, speed_m_s=0.04, seconds=6.0)  # ~24 N, above the 15 N jam level
    assert info["failure_reason"] == "jammed" and not info["success"]
