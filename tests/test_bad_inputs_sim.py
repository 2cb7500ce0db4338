"""Bad inputs a hostile but fair user can hand the simulated tasks, each refused with a named error
instead of a NaN scene, an unstable simulation or an AttributeError (issue: hardening).

    variations   NaN, inf, out of range, unknown fields, non-numbers; out of distribution only on
                 request and never past the task's physical limits
    order        step() or tick() before reset() raises gymnasium's ResetNeeded
    actions      strings, bools and complex numbers are not actions
    registry     `import fawam` registers the four Gymnasium ids without importing MuJoCo
"""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from fawam.sim import TASK_NAMES, TASKS, env_class, gym_id, make_env


@pytest.fixture(scope="module")
def envs():
    return {task: make_env(task, render=False) for task in TASK_NAMES}


def first_field(env) -> tuple[str, float, float]:
    k, (lo, hi) = next(iter(env.variation_ranges.items()))
    return k, lo, hi


# ---- variations ------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("ood", [False, True])
def test_a_non_finite_variation_is_refused_naming_the_field_the_value_and_the_range(envs, task, value, ood):
    env = envs[task]
    k, lo, hi = first_field(env)
    lo, hi = env.variation_limits[k] if ood else (lo, hi)
    with pytest.raises(ValueError, match=rf"{k}={value!r} outside .*\[{lo:.6g}, {hi:.6g}\]"):
        env.reset(seed=0, options={"variation": {k: value}, "out_of_distribution": ood})


@pytest.mark.parametrize("task", TASK_NAMES)
def test_a_finite_variation_past_the_range_is_refused_unless_out_of_distribution_is_asked_for(envs, task):
    env = envs[task]
    k, lo, hi = first_field(env)
    lim_lo, lim_hi = env.variation_limits[k]
    wider = (hi + lim_hi) / 2
    with pytest.raises(ValueError, match=rf"{k}=.*training range .*out_of_distribution"):
        env.reset(seed=0, options={"variation": {k: wider}})
    _, info = env.reset(seed=0, options={"variation": {k: wider}, "out_of_distribution": True})
    assert info["variation"][k] == wider
    for past in (lim_lo - 1e-3, lim_hi + 1e-3, 1e30):
        with pytest.raises(ValueError, match=rf"{k}=.*physical limits \[{lim_lo:.6g}, {lim_hi:.6g}\]"):
            env.reset(seed=0, options={"variation": {k: past}, "out_of_distribution": True})


def test_the_values_that_broke_the_scenes_are_refused(envs):
    # NaN inclination made the whiteboard's geometry NaN (the expert then crashed); a box inside
    # its stop or 1e30 m away made MuJoCo reset the unstable simulation, the tool at the origin.
    with pytest.raises(ValueError, match="inclination_rad=nan"):
        envs["erase_whiteboard"].reset(seed=0, options={"variation": {"inclination_rad": float("nan")}})
    for gap_m in (-0.05, 1e30):
        with pytest.raises(ValueError, match="gap_m="):
            envs["pivot_box"].reset(seed=0, options={"variation": {"gap_m": gap_m}, "out_of_distribution": True})


@pytest.mark.parametrize("value", ["0.01", True, 0.01 + 0j, [0.01], None])
def test_a_variation_that_is_not_one_real_number_is_refused(envs, value):
    with pytest.raises(ValueError, match="height_m"):
        envs["peel_cucumber"].reset(seed=0, options={"variation": {"height_m": value}})


def test_unknown_fields_and_options_are_refused_naming_the_valid_ones(envs):
    env = envs["pivot_box"]
    with pytest.raises(ValueError, match=r"unknown variation 'gap'.*box_y_m.*gap_m.*stop_x_m"):
        env.reset(seed=0, options={"variation": {"gap": 0.01}})
    with pytest.raises(ValueError, match=r"unknown reset options \['variaton'\].*variation.*out_of_distribution"):
        env.reset(seed=0, options={"variaton": {"gap_m": 0.01}})
    with pytest.raises(ValueError, match="out_of_distribution"):
        env.reset(seed=0, options={"variation": {"gap_m": 0.04}, "out_of_distribution": "yes"})


@pytest.mark.parametrize("task", TASK_NAMES)
def test_the_physical_limits_contain_the_training_ranges(task):
    cls = env_class(task)
    assert set(cls.variation_limits) == set(cls.variation_ranges)
    for k, (lo, hi) in cls.variation_ranges.items():
        lim_lo, lim_hi = cls.variation_limits[k]
        assert lim_lo <= lo < hi <= lim_hi and (lim_lo < lo or hi < lim_hi)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_at_every_corner_of_the_physical_limits_the_scene_starts_apart_and_stays_stable(task):
    env = make_env(task, render=False, perturbation=True)
    keys = list(env.variation_limits)
    for corner in itertools.product(*(env.variation_limits[k] for k in keys)):
        options = {"variation": dict(zip(keys, corner)), "out_of_distribution": True}
        env.reset(seed=0, options=options)
        mujoco.mj_forward(env.model, env.data)
        deepest_m = min([float(c.dist) for c in env.data.contact[:env.data.ncon]] or [0.0])
        assert deepest_m > -1e-3, (options, deepest_m)          # nothing starts inside anything
        assert env.contact_force()[0] == 0.0, options           # the tool starts in free air
        for _ in range(15):
            env.step(env.home_pose)
        unstable = [mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC]
        assert all(env.data.warning[w].number == 0 for w in unstable), options
        assert np.allclose(env.tool_pose(), env.home_pose, atol=0.01), options


# ---- order -----------------------------------------------------------------------------------
@pytest.mark.parametrize("call", ["step", "tick"])
def test_step_or_tick_before_reset_raises_reset_needed(call):
    env = make_env("wipe_vase", render=False)
    with pytest.raises(ResetNeeded, match=rf"{call}\(\) before reset\(\)"):
        getattr(env, call)(env.home_pose)
    env.reset(seed=0)
    getattr(env, call)(env.home_pose)


def test_after_a_refused_reset_the_old_episode_does_not_go_on():
    env = make_env("wipe_vase", render=False)
    env.reset(seed=0)
    env.step(env.home_pose)
    with pytest.raises(ValueError):
        env.reset(seed=1, options={"variation": {"inclination_rad": 1.0}})
    with pytest.raises(ResetNeeded):
        env.step(env.home_pose)


# ---- actions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [["0.0"] * 6, [True] * 6, np.zeros(6, dtype=complex), [0.0, 0.0, 0.2, 0.0, 0.0, None]])
def test_strings_bools_and_complex_numbers_are_not_actions(envs, action):
    env = envs["erase_whiteboard"]
    env.reset(seed=0)
    for call in (env.step, env.tick):
        with pytest.raises(ValueError, match="action must hold real numbers"):
            call(action)


def test_integer_actions_are_real_numbers(envs):
    env = envs["erase_whiteboard"]
    env.reset(seed=0)
    env.step(np.zeros(6, dtype=np.int64))
    env.step([0, 0, 0, 0, 0, 0])


# ---- registry --------------------------------------------------------------------------------
def test_import_fawam_registers_the_four_ids_lazily_and_idempotently():
    script = """
import json, sys, warnings
warnings.simplefilter("error")
import gymnasium as gym
import fawam
mujoco_at_import = "mujoco" in sys.modules
ids = sorted(i for i in gym.registry if i.startswith("fawam/"))
from fawam.sim import register_envs
register_envs()  # again: no second registration, no warning
again = sorted(i for i in gym.registry if i.startswith("fawam/"))
made = {}
for i in ids:
    env = gym.make(i, render=False)
    obs, info = env.reset(seed=0)
    made[i] = sorted(info["variation"])
    env.close()
print(json.dumps({"mujoco_at_import": mujoco_at_import, "ids": ids, "again": again, "made": made}))
"""
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["mujoco_at_import"] is False
    assert got["ids"] == got["again"] == sorted(gym_id(t, v) for t in TASKS for v in ("v0", "v1"))
    assert all(got["made"][gym_id(t, v)] == sorted(make_env(t, render=False).variation_ranges)
               for t in TASKS for v in ("v0", "v1"))
