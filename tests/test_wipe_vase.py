"""Wipe Vase: the cleaning rule on constructed wipes along the top line."""

import numpy as np

from fawam.sim.tasks.wipe_vase import WipeVaseEnv, WipeVaseExpert
from fawam.sim.experts import ExpertConfig

MOUNT = 3000.0    # the vase on its stiffest mount (v1's hidden variation): the rule, not the mount
# Force per metre of pressing depth: the press stiffness in series with the mount.
K = 1.0 / (1.0 / WipeVaseEnv(render=False).press_stiffness_n_per_m + 1.0 / MOUNT)

LEVEL = {"variation": {"inclination_rad": 0.0}, "hidden": {"mount_stiffness_n_per_m": MOUNT}}


def wipe(env, depth_m, speed_m_s, seconds):
    """Sponge on the vase's top line (phi = 0) at `depth_m` into it, moving along the axis."""
    obs, info = env.reset(seed=0, options=LEVEL)
    planner = WipeVaseExpert(env, ExpertConfig(mode="privileged"), seed=0)
    planner.reset(obs, info)  # used only for its surface geometry (true, privileged)
    x0 = -0.07
    start = env.tool_pose()
    for k in range(int(seconds * 30)):
        x = x0 + speed_m_s * max(0, k - 40) / 30
        depth = -0.02 + (depth_m + 0.02) * float(np.clip((k - 20) / 30, 0.0, 1.0))  # ramp in gently
        target, _ = planner._wrist_pose(x, 0.0, depth)
        _, _, term, trunc, info = env.step(start + (target - start) * min(1.0, k / 20) if k <= 20 else target)
        if term or trunc:
            break
    return info, env


def test_wiping_in_band_cleans_the_top_row():
    info, env = wipe(WipeVaseEnv(render=False), depth_m=9.0 / K, speed_m_s=0.04, seconds=6.0)
    assert info["progress"] >= 5 / 35  # the top row (7 cells) is under the sponge's path
    assert info["failure_reason"] in (None, "timeout")


def test_pressing_in_band_without_moving_cleans_nothing():
    info, _ = wipe(WipeVaseEnv(render=False, time_limit_s=4.0), depth_m=9.0 / K, speed_m_s=0.0, seconds=5.0)
    assert info["progress"] == 0.0 and info["failure_reason"] == "timeout"


def test_pressing_the_sponge_in_too_hard_jams():
    info, _ = wipe(WipeVaseEnv(render=False), depth_m=23.0 / K, speed_m_s=0.03, seconds=4.0)  # ~23 N > 20 N
    assert info["failure_reason"] == "jammed" and not info["success"]
