"""The Franka robot under the unchanged ControlLoop, against franky-sim on 127.0.0.1 (a MuJoCo FR3
behind libfranka's protocol; fawam.robots.franka.loopback): a scripted square of targets is tracked,
and a hung policy, a target outside the workspace and a killed simulator each leave the arm held
and logged. Skips, naming the reason, where the `franka` extra did not install or the port is taken."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest


def _missing() -> str | None:
    try:
        import franky  # noqa: F401
        import franky_sim  # noqa: F401
    except ImportError as e:
        why = os.environ.get("FAWAM_FRANKA_INSTALL_ERROR") or "the `franka` extra is not installed"
        return f"{why} (import failed: {e})"
    return None


pytestmark = [pytest.mark.skipif(_missing() is not None, reason=str(_missing())), pytest.mark.timeout(240)]

from fawam.robots.franka.config import FrankaConfig  # noqa: E402
from fawam.robots.franka.square import SquarePolicy, square_metrics  # noqa: E402
from fawam.runtime import ControlLoop, RuntimeConfig, SafetyConfig  # noqa: E402


@pytest.fixture(scope="module")
def sim():
    from fawam.robots.franka.loopback import LoopbackBusy, LoopbackSim

    try:
        s = LoopbackSim(max_s=200).start()
    except LoopbackBusy as e:
        pytest.skip(str(e))
    yield s
    s.kill()


@pytest.fixture(scope="module")
def robot(sim):
    from fawam.robots.franka.robot import FrankaRobot

    r = FrankaRobot(FrankaConfig(host=sim.host, realtime="ignore"))
    yield r
    r.close()


class Hold:
    def __init__(self, offset=np.zeros(6)):
        self.offset = np.asarray(offset, dtype=np.float64)

    def predict_chunk(self, obs):
        return np.repeat((obs["proprio"][:6] + self.offset)[None], 30, axis=0), None


class HangsOnSecondCall:
    def __init__(self):
        self.calls, self.release = 0, threading.Event()

    def predict_chunk(self, obs):
        self.calls += 1
        if self.calls > 1:
            self.release.wait(30)
        return np.repeat(obs["proprio"][None, :6], 30, axis=0), None


def _events(rollout, kind, reason=None):
    return [e for e in rollout.events if e["event"] == kind and (reason is None or e.get("reason") == reason)]


def _show(rollout, *reasons):
    """The event lines a fault leaves in events.jsonl (the first of each reason; the end's status
    and error), printed for the record: `pytest -rP` shows them."""
    for reason in reasons:
        print(json.dumps(next(e for e in rollout.events if e.get("reason") == reason or e["event"] == reason)))
    end = rollout.events[-1]
    print(json.dumps({"event": end["event"], "status": end["status"], "error": end["summary"].get("error")}))


def test_a_square_of_targets_is_tracked(robot):
    policy = SquarePolicy(side_m=0.04, speed_m_s=0.04, dwell_s=0.5)
    n0 = len(robot.tick_wall_s)
    with ControlLoop(robot, policy, config=RuntimeConfig(record_trace=True)) as loop:
        out = loop.run(duration_s=policy.duration_s)
    m = square_metrics(out.trace, policy, list(robot.tick_wall_s)[n0 + 1:])
    print(m)
    assert out.summary["error"] is None and not out.summary["status"]["fault"]
    assert out.summary["chunks"]["applied"] >= 6
    meas = out.trace["proprio"][:, :3]
    extent = np.nanmax(meas, axis=0) - np.nanmin(meas, axis=0)   # NaN rows: ticks without a new state
    # It went round. At the default 600 N/m the simulated FR3's joint friction (franky-sim's MuJoCo
    # model: frictionloss up to 1.1 N m) leaves corners 5-20 mm short: bounds, not a tuning target.
    assert extent[0] > 0.015 and extent[1] > 0.015
    assert max(m["corner_error_mm"]) < 30.0 and m["path_error_mm"]["rms"] < 15.0
    assert m["period_ms"]["p50"] == pytest.approx(1e3 / 120, abs=0.5)


def test_a_hung_policy_leaves_the_arm_held_and_logged(robot):
    policy = HangsOnSecondCall()
    cfg = RuntimeConfig(record_trace=True, chunk_deadline_s=0.4, max_missed_deadlines=2)
    try:
        with ControlLoop(robot, policy, config=cfg) as loop:
            out = loop.run(duration_s=10.0)
    finally:
        policy.release.set()
    _show(out, "chunk_deadline")
    assert out.summary["error"]["reason"] == "policy_hung"
    assert _events(out, "safety", "no_chunk") and _events(out, "chunk_deadline")
    last = out.trace["proprio"][-30:, :3]
    assert (np.nanmax(last, axis=0) - np.nanmin(last, axis=0)).max() < 0.002   # still, where it was held
    assert out.summary["ticks"] < 10 * 120


def test_a_target_outside_the_workspace_is_clipped_and_held(robot):
    robot.reset()
    start = robot.read_wrench().proprio[:6]
    lo, hi = start - 0.1, start + 0.1
    hi[0] = start[0] + 0.02                                       # the box ends 2 cm ahead in x
    safety = SafetyConfig(workspace_lo=tuple(lo), workspace_hi=tuple(hi))
    with ControlLoop(robot, Hold([0.15, 0, 0, 0, 0, 0]), config=RuntimeConfig(record_trace=True),
                     safety=safety) as loop:
        out = loop.run(duration_s=2.0)
    _show(out, "workspace")
    assert _events(out, "safety", "workspace")
    assert np.nanmax(out.trace["command"][:, 0]) <= hi[0] + 1e-9
    assert out.trace["proprio"][-1, 0] <= hi[0] + 0.005
    assert robot.status()["workspace_clips"] == 0                 # the safety layer clipped first


def test_a_killed_simulator_is_a_logged_hold_and_a_fault(robot, sim):
    threading.Timer(1.0, sim.kill).start()
    t0 = time.monotonic()
    with ControlLoop(robot, Hold(), config=RuntimeConfig(record_trace=True)) as loop:
        out = loop.run(duration_s=10.0)
    assert time.monotonic() - t0 < 4.0
    _show(out, "wrench_stale")
    assert _events(out, "safety", "wrench_stale")
    fault = out.events[-1]["status"]["fault"]
    assert out.events[-1]["event"] == "rollout_end" and fault["kind"] in ("state_stale", "connection_lost"), fault
    t_close = time.monotonic()
    robot.close()
    assert time.monotonic() - t_close < 2.0                       # closing a dead link does not hang
