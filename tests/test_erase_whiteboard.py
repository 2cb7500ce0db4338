"""Erase Whiteboard: its success rule on a constructed success and constructed failures.

The rules are the same code in both suite versions; the constructed strokes command depths that
only the ideal impedance of suite v0 tracks exactly, so they run there."""

import numpy as np
import pytest

from fawam.sim import make_expert
from fawam.sim.rollout import run_expert_episode
from fawam.sim.tasks.erase_whiteboard import BOARD_CENTER, TOOL_LEN_M, EraseWhiteboardEnv

FLAT = {"variation": {"inclination_rad": 0.0, "height_m": 0.0}}


def hold_at_depth(env, depth_m, seconds, x_m_s=0.0):
    target = np.array([-0.08, 0.0, BOARD_CENTER[2] + TOOL_LEN_M - depth_m, 0, 0, 0])
    start, info = env.tool_pose(), None
    above = np.concatenate([target[:2], start[2:]])
    for k in range(int(seconds * 30)):   # over the start point in 1 s, down onto it in the next
        a = start + (above - start) * min(1.0, k / 30) if k < 30 else above + (target - above) * min(1.0, k / 30 - 1)
        a[0] += x_m_s * k / 30
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return info


def test_privileged_expert_erases_the_board():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    info = run_expert_episode(env, make_expert("erase_whiteboard", env, seed=0), seed=0)
    assert info["success"] and info["failure_reason"] is None
    assert info["progress"] >= 0.95


def test_pressing_without_moving_erases_nothing():
    env = EraseWhiteboardEnv(render=False, suite_version="v0", time_limit_s=3.0)
    env.reset(seed=0, options=FLAT)
    info = hold_at_depth(env, 10.0 / env.press_stiffness_n_per_m, seconds=4.0)
    assert info["progress"] == 0.0 and not info["success"]
    assert info["failure_reason"] == "timeout"


def test_over_pressing_jams():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=0, options=FLAT)
    info = hold_at_depth(env, 32.0 / env.press_stiffness_n_per_m, seconds=3.0, x_m_s=0.03)  # ~32 N, above the 25 N jam level
    assert info["failure_reason"] == "jammed" and not info["success"]


def test_lifting_off_mid_task_is_lost_contact():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=0, options=FLAT)
    hold_at_depth(env, 10.0 / env.press_stiffness_n_per_m, seconds=2.0, x_m_s=0.03)
    info = hold_at_depth(env, -0.03, seconds=3.0)
    assert info["failure_reason"] == "lost_contact"


def test_perturbation_tilts_the_board_at_the_seeded_time():
    env = EraseWhiteboardEnv(render=False, suite_version="v0", perturbation=True)
    env.reset(seed=5)
    theta0, t_p = env.board_theta, env.perturbation["t_s"]
    while env.t_s < t_p - 0.1:
        env.step(env.home_pose)
    assert env.board_theta == pytest.approx(theta0)
    while env.t_s < t_p + env.perturbation_duration_s + 0.05:
        env.step(env.home_pose)
    assert env.board_theta == pytest.approx(theta0 + env.perturbation["delta_inclination_rad"])
