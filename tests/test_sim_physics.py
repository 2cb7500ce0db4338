"""Physics behaviour of the suite: the wrist sensor reads what the contact does.

The constructed presses here command depths and step targets that only an ideal impedance tracks
exactly: they run on suite v0 (the floating tool); tests/test_fr3.py states the v1 arm's own."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from fawam.data.windows import WindowConfig
from fawam.sim import TASK_NAMES, TASKS, make_env
from fawam.sim.env import SimConfig
from fawam.sim.tasks.erase_whiteboard import BOARD_CENTER, TOOL_LEN_M, EraseWhiteboardEnv
from fawam.suite import CAMERAS, CONTROL_HZ, rotation_angles, rotation_matrix

FLAT = {"variation": {"inclination_rad": 0.0, "height_m": 0.0}}


def press(env, depth_m, seconds=2.0, slide_m_s=0.0):
    """Bring the eraser flat onto the board with the target `depth_m` below its surface."""
    target = np.array([0.0, 0.0, BOARD_CENTER[2] + TOOL_LEN_M - depth_m, 0.0, 0.0, 0.0])
    start = env.tool_pose()
    infos = []
    for k in range(int(seconds * 30)):
        a = start + (target - start) * min(1.0, k / 30)
        if k > 45:
            a[0] += slide_m_s * (k - 45) / 30
        _, _, term, trunc, info = env.step(a)
        assert not (term or trunc), info["failure_reason"]
        infos.append(info)
    return infos


def test_pressing_10n_reads_10n_after_taring():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=3, options=FLAT)
    infos = press(env, depth_m=10.0 / env.config.gains.kp_trans_n_per_m, seconds=3.0)
    fz = np.concatenate([i["wrench_filtered"][:, 2] for i in infos[-30:]])
    true = np.concatenate([i["contact_force_n"] for i in infos[-30:]])
    assert abs(true.mean() - 10.0) < 1.0  # the impedance controller delivers the commanded 10 N
    assert abs(fz.mean() - true.mean()) < 0.5


def test_sliding_at_5cm_s_force_is_steady():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=4, options=FLAT)
    infos = press(env, depth_m=10.0 / env.press_stiffness_n_per_m, seconds=3.5, slide_m_s=0.05)
    fz = np.concatenate([i["wrench_filtered"][:, 2] for i in infos[-40:]])
    assert np.std(fz) <= 1.0
    assert infos[-1]["wrench_filtered"][-1, 0] < -1.0  # friction opposes the +x motion


def test_taring_removes_the_tool_weight():
    env = EraseWhiteboardEnv(render=False, suite_version="v0", noise={"force_noise_n": 0.0, "torque_noise_nm": 0.0, "bias_init_n": 0.0,
                                                  "bias_init_nm": 0.0, "drift_n_per_sqrt_s": 0.0,
                                                  "drift_nm_per_sqrt_s": 0.0})
    env.reset(seed=0)
    tool_mass = sum(env.model.body_subtreemass[env.body_id("tool")] for _ in [0])
    # the raw reading carries the tool's weight (environment on tool: gravity pulls down) ...
    assert env.tare.offset[2] == pytest.approx(-tool_mass * 9.81, rel=0.02)
    _, _, _, _, info = env.step(env.tool_pose())
    # ... and the tared, filtered reading in free air is zero
    assert np.abs(info["wrench_filtered"]).max() < 0.02


def test_wrench_is_sampled_at_120hz_four_per_step():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=0)
    ts = []
    for _ in range(30):
        ts += list(env.step(env.tool_pose())[4]["wrench_t_s"])
    np.testing.assert_allclose(np.diff(ts), 1 / 120, atol=1e-9)
    assert ts[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [np.full(6, np.nan), np.array([0, 0, np.inf, 0, 0, 0]), np.zeros(5), np.zeros((2, 6))])
def test_bad_action_raises_and_leaves_state_untouched(bad):
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=0)
    qpos, t = env.data.qpos.copy(), env.data.time
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    np.testing.assert_array_equal(env.data.qpos, qpos)
    assert env.data.time == t


def test_out_of_workspace_target_is_clipped_componentwise():
    env = EraseWhiteboardEnv(render=False, suite_version="v0")
    env.reset(seed=0)
    far = np.array([5.0, -5.0, 0.2, 0.0, 3.0, 0.0])
    clipped, was = env.clip_action(far)
    assert was
    np.testing.assert_allclose(clipped, np.clip(far, env.workspace_lo, env.workspace_hi))
    info = env.step(far)[4]
    assert info["action_clipped"]


def test_unknown_task_names_the_valid_ones():
    with pytest.raises(ValueError, match="erase_whiteboard"):
        make_env("erase_the_moon")


def test_invalid_config_is_refused():
    with pytest.raises(ValueError, match="image size"):
        EraseWhiteboardEnv(image_width=4000)
    with pytest.raises(ValueError, match="unknown SimConfig keys"):
        EraseWhiteboardEnv(camera_fps=99)


def test_registered_id_builds_the_task():
    env = gym.make("fawam/EraseWhiteboard-v0", render=False)
    assert env.unwrapped.task_name == "erase_whiteboard"


def test_ticking_at_120hz_matches_stepping_at_30hz():
    a, b = EraseWhiteboardEnv(render=False), EraseWhiteboardEnv(render=False)
    a.reset(seed=9)
    b.reset(seed=9)
    target = a.tool_pose() + np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.0])
    ticks = [a.tick(target) for _ in range(8)]
    infos = [b.step(target)[4] for _ in range(2)]
    np.testing.assert_array_equal([t["wrench_filtered"] for t in ticks],
                                  np.concatenate([i["wrench_filtered"] for i in infos]))
    assert ticks[-1]["t_s"] == pytest.approx(8 / 120)
    np.testing.assert_array_equal(a.observation()["wrench"], b.observation()["wrench"])
    with pytest.raises(ValueError, match="non-finite"):
        a.tick(np.full(6, np.nan))


def test_the_pose_convention_is_the_hinge_chain():
    """suite.rotation_matrix(rx, ry, rz) = Rx Ry Rz is the tool's orientation in MuJoCo, and
    rotation_angles inverts it."""
    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(b):
        return np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])

    def rz(c):
        return np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])

    env = make_env("erase_whiteboard", render=False, suite_version="v0")
    env.reset(seed=0)
    tool = env.body_id("tool")
    for angles in np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3)):
        R = rotation_matrix(angles)
        np.testing.assert_allclose(R, rx(angles[0]) @ ry(angles[1]) @ rz(angles[2]), atol=1e-12)
        np.testing.assert_allclose(rotation_angles(R), angles, atol=1e-12)
        env.data.qpos[env.robot._qpos[3:]] = angles
        mujoco.mj_kinematics(env.model, env.data)
        np.testing.assert_allclose(env.data.xmat[tool].reshape(3, 3), R, atol=1e-12)
        np.testing.assert_allclose(env.tool_rotation(), R, atol=1e-12)


def test_the_suite_is_one_list_of_tasks_and_cameras():
    assert tuple(TASKS) == TASK_NAMES == WindowConfig().tasks
    assert SimConfig().cameras == CAMERAS == WindowConfig().cameras
    for task in TASK_NAMES:
        env = make_env(task, render=False)
        assert env.task_name == task and gym.spec(TASKS[task][3]).entry_point.endswith(type(env).__name__)
        assert env.metadata["render_fps"] == CONTROL_HZ and env.dt_s == 1.0 / CONTROL_HZ
