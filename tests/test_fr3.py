"""Suite v1: the FR3 arm holds the tool, and a commanded pose is no longer a force."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import fawam  # noqa: F401  (registers the ids)
from fawam.eval.config import EvalCommand, PolicySource, resolve_policy, with_suite_version
from fawam.sim import make_env
from fawam.sim.config import SimConfig
from fawam.sim.fr3 import TORQUE_LIMIT_NM, FR3Arm, rotation_error, solve_ik
from fawam.sim.robot import FloatingTool
from fawam.suite import rotation_matrix

NO_HIDDEN = {"payload_error_kg": 0.0, "grip_offset_m": 0.0, **{f"friction_scale_{i}": 1.0 for i in range(1, 8)}}


def hidden(**changes):
    return {"hidden": {**NO_HIDDEN, **changes}}


def test_the_default_suite_is_the_arm_and_v0_is_the_floating_tool():
    v1, v0 = gym.make("fawam/PeelCucumber-v1", render=False).unwrapped, gym.make("fawam/PeelCucumber-v0", render=False).unwrapped
    assert isinstance(v1.robot, FR3Arm) and isinstance(make_env("peel_cucumber", render=False).robot, FR3Arm)
    assert isinstance(v0.robot, FloatingTool) and v0.suite_version == "v0"
    assert isinstance(make_env("fawam/PeelCucumber-v0", render=False).robot, FloatingTool)


def test_every_task_starts_at_its_home_pose_on_the_arm():
    for task in ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase"):
        env = make_env(task, render=False)
        env.reset(seed=0, options=hidden())
        assert np.abs(env.tool_pose() - env.home_pose).max() < 5e-4, task


def test_v1_draws_the_same_visible_variation_as_v0_and_records_its_hidden_one():
    infos = {v: make_env("wipe_vase", render=False, suite_version=v).reset(seed=7)[1] for v in ("v0", "v1")}
    assert infos["v0"]["variation"] == infos["v1"]["variation"] and infos["v0"]["hidden"] == {}
    h = infos["v1"]["hidden"]
    assert set(h) == {"payload_error_kg", "grip_offset_m", *(f"friction_scale_{i}" for i in range(1, 8)),
                      "mount_stiffness_n_per_m"}
    assert -0.15 <= h["payload_error_kg"] <= 0.15 and -0.012 <= h["grip_offset_m"] <= 0.012
    assert 300.0 <= h["mount_stiffness_n_per_m"] <= 3000.0


def test_v1_stands_the_board_on_a_spring_mount_that_v0_does_not_have():
    """Pressed with a steady force F, the board's mount gives F / k along the board's normal."""
    v0 = make_env("erase_whiteboard", render=False, suite_version="v0")
    assert mujoco.mj_name2id(v0.model, mujoco.mjtObj.mjOBJ_JOINT, "board_mount") < 0
    assert "mount_stiffness_n_per_m" not in v0.hidden_ranges and v0.mount_deflection_m() == 0.0
    env = make_env("erase_whiteboard", render=False)
    env.reset(seed=3, options={"variation": {"inclination_rad": 0.0, "height_m": 0.0},
                               **hidden(mount_stiffness_n_per_m=500.0)})
    assert env.mount_deflection_m() == pytest.approx(0.0, abs=1e-4)     # gravity-compensated at rest
    target = env.tool_pose()
    target[2] -= 0.145           # 27 mm past first touch
    for _ in range(90):
        _, _, term, trunc, info = env.step(target)
        assert not (term or trunc), info["failure_reason"]
    force = float(np.mean(info["contact_force_n"]))
    assert force > 5.0
    assert -env.mount_deflection_m() == pytest.approx(force / 500.0, rel=0.05)
    gap, _ = env.contact_gap()
    assert abs(gap) < 2e-3      # the gap is measured from the board where the mount has moved it


def test_the_cucumber_radius_varies_on_v1_and_the_blade_meets_its_new_top_line():
    env = make_env("peel_cucumber", render=False)
    env.reset(seed=0, options=hidden(cucumber_radius_m=0.025))
    geo = env.geometry()
    assert geo["radius_m"] == 0.025 and geo["top_center"][2] == pytest.approx(env.table_height + 0.05)
    target = env.tool_pose()
    target[:2] = 0.0
    for _ in range(120):
        target[2] = max(target[2] - 0.002, 0.0)
        _, _, term, trunc, info = env.step(target)
        if max(info["contact_force_n"]) > 0.5:
            break
    assert max(info["contact_force_n"]) > 0.5 and abs(env.contact_gap()[0]) < 2e-3
    v0 = make_env("peel_cucumber", render=False, suite_version="v0")
    assert v0.reset(seed=0)[1]["hidden"] == {} and v0.geometry()["radius_m"] == 0.02


def test_hidden_variation_is_checked():
    env = make_env("erase_whiteboard", render=False)
    with pytest.raises(ValueError, match="payload_error_kg"):
        env.reset(seed=0, options=hidden(payload_error_kg=0.5))
    with pytest.raises(ValueError, match="unknown variation"):
        env.reset(seed=0, options={"hidden": {"stiction": 1.0}})
    with pytest.raises(ValueError, match="needs suite v1"):
        make_env("erase_whiteboard", render=False, suite_version="v0").reset(seed=0, options=hidden())
    with pytest.raises(ValueError, match="suite_version"):
        SimConfig(suite_version="v2").validate()


def test_joint_friction_holds_the_wrist_short_of_a_small_move_where_the_floating_tool_arrives():
    step = np.array([0.003, 0.0, -0.003, 0.0, 0.0, 0.0])
    errors = {}
    for version, options in (("v0", None), ("v1", hidden(**{f"friction_scale_{i}": 1.5 for i in range(1, 8)}))):
        env = make_env("erase_whiteboard", render=False, suite_version=version)
        env.reset(seed=1, options=options)
        target = env.home_pose + step
        for _ in range(60):
            env.step(target)
        errors[version] = np.linalg.norm(env.tool_pose()[:3] - target[:3])
    assert errors["v0"] < 2e-4 and errors["v1"] > 1e-3


def test_the_compensation_knows_only_the_configured_payload():
    """A tool heavier than configured by dm leaves exactly dm g at its centre of mass uncompensated."""
    env = make_env("erase_whiteboard", render=False)
    env.reset(seed=0, options=hidden())
    m, d, arm = env.model, env.data, env.robot.controller
    mujoco.mj_step1(m, d)
    nominal = arm.torques()
    arm.payload_error_kg = 0.1
    heavier = arm.torques()
    jac = np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jac, None, d.subtree_com[arm.tool_body], arm.tool_body)
    np.testing.assert_allclose(nominal - heavier, jac[2, arm._dof] * 0.1 * 9.81, atol=1e-9)


def test_the_tool_seated_further_out_reaches_further_below_the_sensor():
    env = make_env("peel_cucumber", render=False)
    env.reset(seed=0, options=hidden(grip_offset_m=0.01))
    np.testing.assert_allclose(env.tool_pose(), env.home_pose, atol=5e-4)   # the sensor face is where it was
    blade = env.tool_point_world([0.0, 0.0, -0.05])
    assert blade[2] == pytest.approx(env.home_pose[2] - 0.06, abs=5e-4)


def test_torques_stay_within_the_joint_limits_for_a_far_target():
    env = make_env("erase_whiteboard", render=False)
    env.reset(seed=0, options=hidden())
    env.robot.command(env.home_pose + np.array([0.25, 0.2, -0.2, 0.5, 0.5, 0.5]))
    mujoco.mj_step1(env.model, env.data)
    tau = env.robot.controller.torques()
    assert np.all(np.abs(tau) <= TORQUE_LIMIT_NM + 1e-12) and np.any(np.abs(tau) == TORQUE_LIMIT_NM)


def test_ik_reaches_a_pose_and_refuses_one_out_of_reach():
    env = make_env("erase_whiteboard", render=False)
    pose = np.array([0.1, -0.1, 0.2, 0.1, -0.2, 0.3])
    q = solve_ik(env.model, pose)
    d = mujoco.MjData(env.model)
    d.qpos[env.robot.controller.qadr] = q
    mujoco.mj_kinematics(env.model, d)
    site = env.model.site("ft_site").id
    np.testing.assert_allclose(d.site_xpos[site], pose[:3], atol=1e-4)
    assert np.linalg.norm(rotation_error(rotation_matrix(pose[3:]) @ d.site_xmat[site].reshape(3, 3).T)) < 1e-3
    with pytest.raises(ValueError, match="no joint configuration"):
        solve_ik(env.model, np.array([1.5, 0.0, 0.2, 0.0, 0.0, 0.0]))


def test_a_checkpoint_is_evaluated_on_its_own_suite_unless_asked():
    v0 = PolicySource("checkpoint", "some/checkpoint", 30, "v0", (128, 96), {"policy": {}, "corrector": None})
    assert with_suite_version(EvalCommand(policy="some/checkpoint"), v0).suite_version == "v0"
    with pytest.raises(ValueError, match="trained on suite v0.*--other-suite"):
        with_suite_version(EvalCommand(policy="some/checkpoint", suite_version="v1"), v0)
    assert with_suite_version(EvalCommand(policy="some/checkpoint", suite_version="v1", other_suite=True),
                              v0).suite_version == "v1"
    scripted = EvalCommand(policy="scripted:anchored")
    assert with_suite_version(scripted, resolve_policy(scripted)).suite_version == "v1"


def sliding_force(version: str, options: dict | None = None) -> tuple[float, float]:
    """(mean true force, mean tared reading) while sliding the eraser at 5 cm/s, its target
    10 N / K into the flat board."""
    from fawam.sim.tasks.erase_whiteboard import BOARD_CENTER, TOOL_LEN_M

    env = make_env("erase_whiteboard", render=False, suite_version=version)
    if version == "v1":     # the board on its stiffest mount: the robot's effects, not the mount's
        options = {"hidden": {**(options or hidden())["hidden"], "mount_stiffness_n_per_m": 3000.0}}
    env.reset(seed=3, options={"variation": {"inclination_rad": 0.0, "height_m": 0.0}, **(options or {})})
    start = env.tool_pose()
    target = np.array([-0.08, 0.0, BOARD_CENTER[2] + TOOL_LEN_M - 10.0 / env.press_stiffness_n_per_m, 0, 0, 0])
    true, read = [], []
    for k in range(150):
        a = start + (target - start) * min(1.0, k / 60)
        a[0] += 0.05 * max(0, k - 90) / 30
        _, _, term, trunc, info = env.step(a)
        assert not (term or trunc), info["failure_reason"]
        if k >= 110:
            true.extend(info["contact_force_n"])
            read.extend(info["wrench_filtered"][:, 2])
    return float(np.mean(true)), float(np.mean(read))


def test_on_the_arm_a_commanded_depth_no_longer_fixes_the_force():
    """v0 presses K x depth (10 N) to a tenth of a newton; on the FR3 the same commanded depth
    presses by the payload error's weight more or less, and by a centimetre of grip offset's worth
    of depth more; the tared sensor reads the true force throughout."""
    true_v0, read_v0 = sliding_force("v0")
    assert abs(true_v0 - 10.0) < 0.3 and abs(read_v0 - true_v0) < 0.3
    light, read = sliding_force("v1", hidden(payload_error_kg=-0.15))
    heavy, _ = sliding_force("v1", hidden(payload_error_kg=0.15))
    contact = 1.0 / (1.0 / 1e4 + 1.0 / 3000.0)      # the pad in series with the board's mount
    assert heavy - light == pytest.approx(0.3 * 9.81 * contact / (600.0 + contact), abs=0.3) and abs(read - light) < 0.5
    deep, _ = sliding_force("v1", hidden(grip_offset_m=0.012))
    assert deep - sliding_force("v1", hidden())[0] > 5.0
