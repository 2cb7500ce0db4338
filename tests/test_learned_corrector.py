"""The trained corrector runs inside the runtime loop, fed the windows it was trained on."""

import numpy as np
import torch

from fawam.data.normalize import Normalizer, Stats
from fawam.models.residual import Corrector, ResidualConfig, ResidualCorrector
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.runtime.loop import ControlLoop, RuntimeConfig
from fawam.runtime.policy import ConstantPolicy
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot


def corrector(variant="full"):
    torch.manual_seed(0)
    cfg = ResidualConfig(variant=variant)
    ones = lambda d: Stats(np.zeros(d), np.ones(d), -np.ones(d), np.ones(d), 1)  # noqa: E731
    norm = Normalizer({"wrench": ones(6), "wrench_error": ones(6), "base_delta": ones(6), "proprio": ones(12),
                       "residual": ones(6)})
    return Corrector(ResidualCorrector(cfg), norm)


class Spy:
    def __init__(self, inner):
        self.inner, self.config, self.seen = inner, inner.config, []

    def step(self, wrench_window, proprio, base_actions, pred_wrenches=None, wrench_error=None):
        self.seen.append(wrench_error)
        return self.inner.step(wrench_window, proprio, base_actions, pred_wrenches, wrench_error)


def test_tracking_error_is_taken_at_the_30hz_step_ends():
    spy = Spy(corrector())
    c = LearnedCorrector(spy)
    measured = np.tile(np.arange(60, dtype=float)[:, None], (1, 6))  # sample i reads i
    c.step(measured, np.zeros((60, 6)), np.zeros((10, 6)), np.zeros((10, 6)), np.zeros(12))
    np.testing.assert_array_equal(spy.seen[0][:, 0], np.arange(23, 60, 4))  # the last sample of each step


def test_without_a_predicted_wrench_the_full_corrector_does_not_fire():
    residual, gate = LearnedCorrector(corrector()).step(np.zeros((60, 6)), None, np.zeros((10, 6)), None, np.zeros(12))
    assert gate == 0.0 and not residual.any()


def test_the_learned_corrector_runs_in_the_closed_loop_at_10hz():
    env = make_env("erase_whiteboard", render=False)
    pose = env.home_pose.copy()
    policy = ConstantPolicy(pose, wrench=np.zeros(6))
    with ControlLoop(SimRobot(env), policy, LearnedCorrector(corrector()), RuntimeConfig(record_trace=True)) as loop:
        r = loop.run(seed=0, duration_s=3.0)
    assert r.summary["corrector"]["calls"] == 30
    assert np.all(np.isfinite(r.trace["command"]))
