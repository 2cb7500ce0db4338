"""Behaviour every task of the suite shares: gymnasium conformance, a constructed success by the
privileged expert, the time limit, seeded variation and the switchable perturbation."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from fawam.sim import TASK_NAMES, make_env, make_expert
from fawam.sim.env import FAILURE_REASONS, ContactTaskEnv
from fawam.sim.experts import Expert
from fawam.sim.rollout import run_expert_episode


@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env_passes_with_and_without_cameras(task):
    check_env(make_env(task, render=True, image_width=64, image_height=48), skip_render_check=True)
    check_env(make_env(task, render=False), skip_render_check=True)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_privileged_expert_succeeds_by_the_task_rule(task):
    env = make_env(task, render=False)
    info = run_expert_episode(env, make_expert(task, env, seed=1), seed=1)
    assert info["success"], info["failure_reason"]
    assert info["failure_reason"] is None and info["t_s"] < env.config.time_limit_s


@pytest.mark.parametrize("task", TASK_NAMES)
def test_holding_still_times_out_unsuccessfully(task):
    env = make_env(task, render=False, time_limit_s=2.0)
    env.reset(seed=0)
    for _ in range(70):
        _, reward, term, trunc, info = env.step(env.home_pose)
        if term or trunc:
            break
    assert trunc and not term and reward == 0.0
    assert info["failure_reason"] == "timeout" and not info["success"]


@pytest.mark.parametrize("task", TASK_NAMES)
def test_variation_is_seeded_and_within_range(task):
    env = make_env(task, render=False)
    a = env.reset(seed=7)[1]["variation"]
    assert a == env.reset(seed=7)[1]["variation"]
    assert a != env.reset(seed=8)[1]["variation"]
    for k, (lo, hi) in env.variation_ranges.items():
        assert lo <= a[k] <= hi


@pytest.mark.parametrize("task", TASK_NAMES)
def test_perturbation_changes_the_geometry_only_when_switched_on(task):
    def geometry_after(perturbation: bool) -> dict:
        env = make_env(task, render=False, perturbation=perturbation, time_limit_s=20.0)
        env.reset(seed=3)
        t_end = env.perturbation["t_s"] + env.perturbation_duration_s + 0.1
        before = env.geometry()
        while env.t_s < t_end:
            env.step(env.home_pose)
        return before, env.geometry()

    before, after = geometry_after(False)
    assert _same(before, after)
    before, after = geometry_after(True)
    assert not _same(before, after)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_failure_reasons_are_from_the_fixed_list(task):
    env = make_env(task, render=False)
    for seed in (0, 1):
        expert = make_expert(task, env, mode="noisy", seed=seed)
        info = run_expert_episode(env, expert, seed=seed)
        assert info["success"] or info["failure_reason"] in FAILURE_REASONS


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_gives_the_operator_its_force_band_target_and_contact_gap(task):
    env = make_env(task, render=False)
    env.reset(seed=0)
    lo, hi = env.force_band_n
    # Pivot Box starts with the finger above the box: no push on the end face is wanted yet
    assert (0 < lo if task != "pivot_box" else lo == 0) and lo < env.nominal_force_n < hi < env.max_force_n
    gap, normal = env.contact_gap()
    assert gap > 0.0 and np.linalg.norm(normal) == pytest.approx(1.0)   # the tool starts above the surface
    err, direction = env.contact_place_error()
    assert (direction is None and err == 0.0) == (task != "pivot_box")


def test_a_task_without_hooks_wants_no_contact_and_has_no_place():
    assert ContactTaskEnv.force_band_n == (0.0, np.inf) and ContactTaskEnv.nominal_force_n == 0.0
    assert ContactTaskEnv.contact_place_error(None) == (0.0, None)
    with pytest.raises(NotImplementedError):
        ContactTaskEnv.contact_gap(None)
    with pytest.raises(NotImplementedError):
        Expert.planned_force_world(None)


def _same(a: dict, b: dict) -> bool:
    return all(np.allclose(np.asarray(a[k], dtype=float), np.asarray(b[k], dtype=float)) for k in a)


def _run_on_episode(run_on: bool, lift_after_success: bool = False):
    env = make_env("erase_whiteboard", render=False, run_on=run_on)
    expert = make_expert("erase_whiteboard", env, seed=3)
    obs, info = env.reset(seed=3)
    expert.reset(obs, info)
    while True:
        action = expert.act(obs)
        if lift_after_success and info["success"]:
            action = env.home_pose.copy()
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return env, info, truncated


def test_demonstrations_run_on_after_success_and_evaluation_ends_at_it():
    env, ended, _ = _run_on_episode(False)
    assert ended["success"] and ended["t_s"] == pytest.approx(ended["success_t_s"])
    env, info, truncated = _run_on_episode(True)
    assert info["success"] and info["failure_reason"] is None and not truncated
    assert info["success_t_s"] == pytest.approx(ended["success_t_s"])       # same physics up to success
    assert info["t_s"] - info["success_t_s"] == pytest.approx(env.run_on_s, abs=1.0 / 30)
    assert make_env("peel_cucumber", render=False, run_on=True).run_on_s == 0.0   # only stroking tasks run on


def test_a_failure_rule_during_the_run_on_ends_it_without_revoking_success():
    env, info, _ = _run_on_episode(True, lift_after_success=True)    # lifts off: lost contact after 2 s
    assert info["success"] and info["failure_reason"] is None
    assert env.config.lost_contact_s <= info["t_s"] - info["success_t_s"] < env.run_on_s
