"""The trained corrector runs inside the runtime loop, fed the windows it was trained on."""

import numpy as np
import torch

from fawam.data.normalize import Normalizer, Stats
from fawam.models.residual import ResidualConfig, ResidualCorrector
from fawam.policies.residual_corrector import LearnedCorrector
from fawam.runtime import ControlLoop, CorrectorInputs, RuntimeConfig
from fawam.runtime.policy import ConstantPolicy
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot


def unit_normalizer():
    ones = lambda d: Stats(np.zeros(d), np.ones(d), -np.ones(d), np.ones(d), 1)  # noqa: E731
    return Normalizer({"wrench": ones(6), "wrench_error": ones(6), "base_delta": ones(6), "proprio": ones(12),
                       "residual": ones(6)})


def corrector(variant="full", cls=LearnedCorrector):
    torch.manual_seed(0)
    return cls(ResidualCorrector(ResidualConfig(variant=variant)), unit_normalizer())


class Spy(LearnedCorrector):
    """Records the tracking error the network is given."""

    def predict(self, features):
        self.seen = getattr(self, "seen", []) + [features["wrench_error"]]
        return super().predict(features)


def test_tracking_error_is_taken_at_the_30hz_step_ends():
    c = corrector(cls=Spy)
    measured = np.tile(np.arange(60, dtype=float)[:, None], (1, 6))  # sample i reads i
    c.step(CorrectorInputs(measured, np.zeros((60, 6)), np.zeros((30, 6)), np.zeros((30, 6)), 0, np.zeros(12)))
    np.testing.assert_array_equal(c.seen[0][:, 0], np.arange(23, 60, 4))  # the last sample of each step


def test_without_a_predicted_wrench_the_full_corrector_does_not_fire():
    x = CorrectorInputs(np.zeros((60, 6)), None, np.zeros((30, 6)), None, 0, np.zeros(12))
    residual, gate = corrector().step(x)
    assert gate == 0.0 and not residual.any()


def test_the_learned_corrector_runs_in_the_closed_loop_at_10hz():
    env = make_env("erase_whiteboard", render=False)
    pose = env.home_pose.copy()
    policy = ConstantPolicy(pose, wrench=np.zeros(6))
    with ControlLoop(SimRobot(env), policy, corrector(), RuntimeConfig(record_trace=True)) as loop:
        r = loop.run(seed=0, duration_s=3.0)
    assert r.summary["corrector"]["calls"] == 30
    assert np.all(np.isfinite(r.trace["command"]))
