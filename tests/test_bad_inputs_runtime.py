"""A policy that never returns, or returns late, must not hang the robot (issue: hardening).

    hung        in the ideal and latency-aware simulated modes and on a realtime robot, run()
                returns within a bounded time: deadlines missed, the robot held, the rollout
                ended with error "policy_hung", the events and the summary say so
    end         a rollout that ends while the call runs on does not wait past the deadline; the
                next run refuses (PolicyHungError) until the call returns, then runs as usual
    slow once   a chunk past its deadline is discarded, and the recovered policy's next chunk is used
    close       returns at once with the policy hung inside a call; the worker thread is a daemon
"""

import threading
import time

import numpy as np
import pytest
from test_runtime_loop import WallClockRobot

from fawam.runtime import ConstantPolicy, ControlLoop, PolicyHungError, RuntimeConfig
from fawam.runtime.policy import ChunkWorker
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot

MODES = ("ideal", "latency_aware", "realtime")


@pytest.fixture(scope="module")
def env():
    e = make_env("erase_whiteboard", render=False)
    yield e
    e.close()


@pytest.fixture
def release():
    """Set at the end of the test, so every call still blocked in a policy returns."""
    event = threading.Event()
    yield event
    event.set()


class HungPolicy(ConstantPolicy):
    """Every predict_chunk call blocks until `release` is set."""

    def __init__(self, pose, release):
        super().__init__(pose)
        self.release = release

    def predict_chunk(self, obs):
        self.release.wait()
        return super().predict_chunk(obs)


class SlowOncePolicy:
    """Call k returns a chunk holding `pose + (k + 1) mm` along x; the first call takes `slow_s`."""

    def __init__(self, pose, slow_s):
        self.pose, self.slow_s, self.calls = np.asarray(pose, dtype=float), slow_s, 0

    def pose_of(self, call):
        return self.pose + [0.001 * (call + 1), 0, 0, 0, 0, 0]

    def predict_chunk(self, obs):
        k, self.calls = self.calls, self.calls + 1
        if k == 0:
            time.sleep(self.slow_s)
        return np.tile(self.pose_of(k), (30, 1)), None


def bounded(fn, limit_s):
    """fn() on a thread: (its result, wall seconds); fails if it has not returned within limit_s."""
    out = {}

    def call():
        try:
            out["result"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed back to the test
            out["error"] = e

    t0 = time.perf_counter()
    thread = threading.Thread(target=call, daemon=True)
    thread.start()
    thread.join(limit_s)
    assert not thread.is_alive(), f"{getattr(fn, '__name__', fn)} did not return within {limit_s} s"
    if "error" in out:
        raise out["error"]
    return out["result"], time.perf_counter() - t0


def make_loop(mode, env, policy, deadline_s, **cfg):
    """A loop in `mode` whose deadline (loop or wall clock, as the mode has it) is `deadline_s`."""
    if mode == "ideal":
        cfg["ideal_deadline_s"] = deadline_s
    else:
        cfg["chunk_deadline_s"] = deadline_s
    robot = WallClockRobot() if mode == "realtime" else SimRobot(env)
    return robot, ControlLoop(robot, policy, config=RuntimeConfig(latency_aware=mode == "latency_aware",
                                                                   record_trace=True, **cfg))


def commands(robot, rollout):
    if isinstance(robot, WallClockRobot):
        return np.array([c for _, c in robot.commands])
    return rollout.trace["command"]


# ---- a policy that never returns -------------------------------------------------------------------

@pytest.mark.parametrize("mode", MODES)
def test_a_hung_policy_ends_the_rollout_with_a_clear_error_and_the_robot_held(env, release, mode):
    robot, loop = make_loop(mode, env, HungPolicy(env.home_pose, release), 0.3, max_missed_deadlines=3)
    r, wall_s = bounded(lambda: loop.run(seed=0, duration_s=10.0), 20.0)
    s = r.summary
    assert s["error"]["reason"] == "policy_hung" and s["error"]["missed_deadlines"] == 3
    assert "0.3 s deadline" in s["error"]["message"] and "held" in s["error"]["message"]
    assert s["chunks"]["deadline_missed"] == 3 and s["chunks"]["applied"] == 0 and s["chunks"]["abandoned"] == 0
    assert s["chunks"]["deadline_s"] == 0.3 and s["chunks"]["deadline_clock"] == ("wall" if mode == "ideal" else "loop")
    misses = [e for e in r.events if e["event"] == "chunk_deadline"]
    assert [e["in_a_row"] for e in misses] == [1, 2, 3] and all(e["id"] == 0 for e in misses)
    assert [e["response"] for e in misses] == ["hold", "hold", "end_rollout"]
    t_sim = [e["t_sim_s"] for e in misses]
    if mode == "ideal":        # simulated time stands still while a due chunk is awaited: the first miss is
        # at the request; the later ones (wall-clock deadlines of the same call, the robot held in
        # between) come by the next request time at the latest, sooner when ticks are slow
        assert all(e["wall_s"] >= 0.3 * (i + 1) - 1e-3 for i, e in enumerate(misses))   # the wall clock's
        assert t_sim[0] == 0.0 and t_sim == sorted(t_sim) and t_sim[2] <= 1.0 + 1 / 120 + 1e-9
    else:                      # the m-th miss of the call at m deadlines on the loop clock (a loaded
        # machine runs a realtime loop's ticks late, hence the tolerance)
        assert t_sim == pytest.approx([0.3, 0.6, 0.9], abs=0.15)
    assert wall_s < 6.0 and s["sim_time_s"] < 10.0      # ended early, not at the 10 s duration
    sent = commands(robot, r)
    assert len(sent) > 0 and np.all(sent == sent[0])    # held where the robot started
    assert s["safety"]["no_chunk"]["onsets"] == 1
    _, close_s = bounded(loop.close, 2.0)
    assert close_s < 0.5


@pytest.mark.parametrize("duration_s", [0.2, 0.5])
def test_a_rollout_ending_with_the_call_running_neither_waits_past_the_deadline_nor_reuses_the_policy(
        env, release, duration_s):
    policy = HungPolicy(env.home_pose, release)
    _, loop = make_loop("latency_aware", env, policy, 0.3, max_missed_deadlines=3)
    r, wall_s = bounded(lambda: loop.run(seed=0, duration_s=duration_s), 10.0)
    s = r.summary
    assert s["error"] is None and s["chunks"]["deadline_missed"] == 1 and s["chunks"]["abandoned"] == 0
    assert wall_s < 0.3 + 0.5                           # the end waits until the first deadline at most
    assert r.events[-2]["event"] == "chunk_abandoned" and r.events[-1]["event"] == "rollout_end"
    with pytest.raises(PolicyHungError, match="request 0 of an earlier rollout"):
        bounded(lambda: loop.run(seed=1, duration_s=1.0), 5.0)
    release.set()                                       # the call returns: the policy can be used again
    r2, _ = bounded(lambda: loop.run(seed=1, duration_s=2.0), 20.0)
    assert r2.summary["error"] is None and r2.summary["chunks"]["applied"] == 2
    assert r2.summary["chunks"]["deadline_missed"] == 0
    loop.close()


# ---- a policy that is slow once ------------------------------------------------------------------

@pytest.mark.parametrize("mode", MODES)
def test_a_chunk_past_its_deadline_is_discarded_and_the_recovered_policy_is_used(env, mode):
    policy = SlowOncePolicy(env.home_pose, slow_s=0.45)
    robot, loop = make_loop(mode, env, policy, 0.3, max_missed_deadlines=2)
    with loop:
        r, _ = bounded(lambda: loop.run(seed=0, duration_s=3.0), 20.0)
    s = r.summary
    assert s["error"] is None and s["chunks"]["deadline_missed"] == 1 and s["chunks"]["late"] == 1
    late = [e for e in r.events if e["event"] == "chunk_arrival" and e["status"] == "late"]
    assert [e["id"] for e in late] == [0] and late[0]["inference_s"] >= 0.45
    starts = s["chunks"]["starts"]
    assert [c["id"] for c in starts] == [1, 2] and starts[0]["request_t_s"] == pytest.approx(1.0, abs=0.1 if mode == "realtime" else 0.02)
    sent = commands(robot, r)
    if mode == "realtime":
        sent_t = np.array([t for t, _ in robot.commands])
        assert np.all(sent[sent_t < 0.95] == sent[0])             # held while no chunk was in time
        assert np.any(np.all(np.isclose(sent, policy.pose_of(1)), axis=1))   # then the next call's chunk ran
    else:
        base = r.trace["base"]
        assert np.all(np.isnan(base[:120]))                       # chunk 0 never applied
        assert np.allclose(base[-1], policy.pose_of(2))
        assert np.allclose(base[int(round(starts[0]["t_s"] * 120))], policy.pose_of(1))
    assert not np.any(np.all(np.isclose(sent, policy.pose_of(0)), axis=1))   # the late chunk never reached the robot


# ---- close ------------------------------------------------------------------------------------------

def test_close_returns_at_once_with_the_policy_hung_inside_a_call(release):
    worker = ChunkWorker(HungPolicy(np.zeros(6), release))
    worker.submit(0, {})
    assert not worker.wait(0.05) and worker.pending
    threads = [t for t in threading.enumerate() if t.name.startswith("fawam-chunk") and t.is_alive()]
    assert threads and all(t.daemon for t in threads)    # a hung one does not keep the process alive
    _, close_s = bounded(worker.close, 5.0)
    assert close_s < 0.5


# ---- config -------------------------------------------------------------------------------------------

def test_the_default_deadline_is_half_a_second_past_the_chunk_period_or_its_horizon():
    assert RuntimeConfig().deadline_s == pytest.approx(1.5)
    assert RuntimeConfig(chunk_len=90).deadline_s == pytest.approx(3.5)        # 3 s of actions per chunk
    assert RuntimeConfig(chunk_len=15, chunk_period_s=0.25).deadline_s == pytest.approx(1.0)
    assert RuntimeConfig(chunk_deadline_s=0.2).deadline_s == 0.2 and RuntimeConfig().ideal_deadline_s == 60.0
    for bad in ({"chunk_deadline_s": 0.0}, {"chunk_deadline_s": float("nan")}, {"ideal_deadline_s": -1.0},
                {"max_missed_deadlines": 0}, {"max_missed_deadlines": 2.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RuntimeConfig(**bad).validate()
