"""The Franka robot's start checks and fault paths against a fake franky module (tests/franka_fake.py):
a reflex, a lost connection and a stale state stream each stop new samples (the safety layer holds
and logs) and are reported by status(); recovery runs only when the config enables it."""

from __future__ import annotations

import numpy as np
import pytest
from franka_fake import ControlException, NetworkException, fake_franky

from fawam.robots.franka.config import FrankaConfig
from fawam.robots.franka.robot import FrankaRobot, WorkspaceError
from fawam.robots.franka.wrench import FTSensorWrench
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim.fr3 import SENSOR_THICKNESS_M


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, d):
        self.t += d


def make(config=None, **kw):
    fr, clock = fake_franky(), Clock()
    robot = FrankaRobot(config or FrankaConfig(host="fake", tare_samples=4), franky=fr, clock=clock,
                        sleep=clock.sleep, **kw)
    return robot, fr, clock


def ticks(robot, n):
    for _ in range(n):
        robot.command(robot.read_wrench().proprio[:6])
        robot.advance()


def test_reset_holds_the_measured_pose_and_tares():
    robot, fr, _ = make()
    info = robot.reset()
    # the fake flange at (0.5, 0, 0.5) facing down; the wrist is the sensor's thickness below it,
    # an eighth of a turn about z (fawam.sim.fr3.FLANGE_TO_WRIST)
    np.testing.assert_allclose(info["pose"], [0.5, 0, 0.5 - SENSOR_THICKNESS_M, 0, 0, np.pi / 4], atol=1e-12)
    assert fr.last.kw["realtime_config"] == "enforce"
    fr.last.wrench = np.array([0.0, 0.0, 2.0, 0, 0, 0])        # the robot pushes 2 N along K's z (down here)
    ticks(robot, 30)
    s = robot.read_wrench()
    # environment on tool: 2 N back up, +z of the wrist frame (K is the flange, the wrist its half turn)
    np.testing.assert_allclose(s.wrench_raw[:3], [0, 0, 2.0], atol=1e-12)
    assert s.wrench_filtered[2] == pytest.approx(2.0, abs=0.05)   # tared at zero, low-passed, settled
    assert robot.status()["done"] is False


def test_a_pose_outside_the_box_refuses_to_start_and_says_where():
    robot, fr, _ = make(FrankaConfig(host="fake", workspace_hi=(0.45, 0.25, 0.75, 0.6, 0.6, 3.2)))
    with pytest.raises(WorkspaceError, match=r"x 0.5 > hi 0.45"):
        robot.reset()
    assert not fr.last.in_control                                   # never engaged


def test_robot_errors_refuse_to_start_unless_recovery_is_enabled():
    robot, fr, _ = make()
    robot.connect = lambda: None
    robot.arm = fr.Robot("fake")
    robot.arm.has_errors = True
    with pytest.raises(RuntimeError, match="auto_recover"):
        robot.reset()
    robot, fr, _ = make(FrankaConfig(host="fake", tare_samples=4, auto_recover=True))
    robot.connect()
    fr.last.has_errors = True
    robot.reset()
    assert fr.last.recoveries == 1


@pytest.mark.parametrize("fault, kind", [("reflex", "reflex"), ("network", "connection_lost"),
                                         ("frozen", "state_stale"), ("stopped", "control_lost")])
def test_each_fault_freezes_the_samples_and_ends_the_episode(fault, kind):
    robot, fr, clock = make()
    robot.reset()
    ticks(robot, 5)
    arm = fr.last
    if fault == "reflex":
        arm.pending = ControlException("libfranka: Move command aborted: cartesian_reflex")
    elif fault == "network":
        arm.pending = NetworkException("libfranka: UDP receive: Timeout")
    elif fault == "frozen":
        arm.frozen = True
    else:
        arm.in_control = False
    last = robot.read_wrench().t_s
    ticks(robot, 3 if fault != "frozen" else 8)
    st = robot.status()
    assert st["fault"]["kind"] == kind and st["failure_reason"] == f"robot_fault: {kind}"
    assert robot.read_wrench().t_s == last or fault == "frozen"        # no new sample after the fault
    frozen_t = robot.read_wrench().t_s
    n_targets = len(arm.targets)
    ticks(robot, 30)
    assert robot.read_wrench().t_s == frozen_t and len(arm.targets) == n_targets  # nothing sent to a faulted arm
    assert robot.status()["done"] and robot.status()["fault"]["recovery"] is None   # auto_recover is off


def test_recovery_runs_only_when_enabled_and_only_where_a_link_remains():
    robot, fr, _ = make(FrankaConfig(host="fake", tare_samples=4, auto_recover=True))
    robot.reset()
    fr.last.pending = ControlException("joint_reflex")
    ticks(robot, 2)
    assert robot.status()["fault"]["recovery"].startswith("recovered") and fr.last.recoveries == 1
    robot, fr, _ = make(FrankaConfig(host="fake", tare_samples=4, auto_recover=True))
    robot.reset()
    fr.last.pending = NetworkException("UDP receive: Timeout")
    ticks(robot, 2)
    assert robot.status()["fault"]["recovery"].startswith("not tried") and fr.last.recoveries == 0


def test_a_target_outside_the_box_is_clipped_and_counted():
    robot, fr, _ = make()
    robot.reset()
    robot.command(np.array([2.0, 0.0, 0.5, 0.0, 0.0, 0.0]))
    assert robot.status()["workspace_clips"] == 1
    assert fr.last.targets[-1][0, 3] == pytest.approx(0.7)          # the box's x limit, in EE coordinates
    with pytest.raises(ValueError, match="finite"):
        robot.command(np.array([np.nan] * 6))


def test_a_wrist_sensor_source_is_tared_and_filtered_the_same_way():
    readings = iter([(i * 0.001, [1.0, 0, 0, 0, 0, 0]) for i in range(4)] + [(1.0 + i, [3.0, 0, 0, 0, 0, 0])
                                                                            for i in range(100)])
    robot, fr, _ = make(wrench_source=FTSensorWrench(poll=lambda: next(readings)))
    info = robot.reset()
    np.testing.assert_allclose(info["tare_offset"], [1.0, 0, 0, 0, 0, 0])
    ticks(robot, 60)
    assert robot.read_wrench().wrench_filtered[0] == pytest.approx(2.0, abs=0.02)
    src = FTSensorWrench()
    src.push(5.0, [0, 1, 0, 0, 0, 0])
    src.push(6.0, [0, 2, 0, 0, 0, 0])
    t, w = src.read(None, np.eye(4), 6.5)
    assert t == 6.0 and w[1] == 2.0                                  # the newest reading


class Hold:
    def predict_chunk(self, obs):
        return np.repeat(obs["proprio"][None, :6], 30, axis=0), None


def test_a_reflex_under_the_control_loop_is_a_logged_hold_then_the_end(tmp_path):
    robot, fr, clock = make()
    calls = {"n": 0}
    orig = robot.advance

    def advance():
        calls["n"] += 1
        if calls["n"] == 40:
            fr.last.pending = ControlException("libfranka: Move command aborted: cartesian_reflex")
        orig()

    robot.advance = advance
    with ControlLoop(robot, Hold(), config=RuntimeConfig()) as loop:
        out = loop.run(duration_s=2.0, log_dir=tmp_path)
    kinds = [(e["event"], e.get("reason")) for e in out.events]
    assert ("safety", "wrench_stale") in kinds
    end = out.events[-1]
    assert end["event"] == "rollout_end" and end["status"]["fault"]["kind"] == "reflex"
    assert "cartesian_reflex" in end["status"]["fault"]["message"]
    assert out.summary["ticks"] < 240 and (tmp_path / "events.jsonl").exists()


def test_the_dry_run_prints_the_first_chunk_and_the_limits_without_moving(capsys):
    from fawam.cli import build_parser
    from fawam.robots.franka.command import _dry_run

    robot, fr, _ = make()
    assert _dry_run(robot, Hold()) == 0
    out = capsys.readouterr().out
    assert "first chunk [30, 6]" in out and "workspace hi" in out and "max_force_n" in out
    assert not fr.last.in_control and not fr.last.targets            # no motion was started
    args = build_parser().parse_args(["run", "--robot", "franka", "--host", "h", "--policy", "ws://x:1",
                                      "--dry-run", "--camera", "wrist=0"])
    assert (args.host, args.dry_run, args.camera) == ("h", True, ["wrist=0"])


def test_run_hands_the_policy_the_instruction_it_was_trained_on_for_the_task():
    from types import SimpleNamespace

    from fawam.robots.franka.command import RunCommand, _instruction

    trained = SimpleNamespace(instructions={"erase_whiteboard": "erase the ink from the whiteboard"})
    served = SimpleNamespace(metadata={"instructions": {"wipe_vase": "wipe the dirt off the side of the vase"}})
    assert _instruction(RunCommand(policy="p", task="erase_whiteboard"), trained) == "erase the ink from the whiteboard"
    assert _instruction(RunCommand(policy="ws://x:1", task="wipe_vase"), served) == "wipe the dirt off the side of the vase"
    assert _instruction(RunCommand(policy="p"), trained) == ""
    with pytest.raises(ValueError, match="not one the policy was trained on"):
        _instruction(RunCommand(policy="p", task="peel_cucumber"), trained)
