"""The multi-rate loop: it keeps its rates, splices chunks where they belong in time, charges
inference to simulated time in latency-aware mode, gates the corrector exactly, and logs it all."""

import ast
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fawam.policies.residual_corrector import pad_rows
from fawam.runtime import (ChunkPolicy, CommandHook, ConstantPolicy, ControlLoop, Corrector, NullCorrector,
                           ReplayPolicy, Robot, RuntimeConfig, SafetyConfig, read_events)
from fawam.sim import make_env, make_expert
from fawam.sim.robot_io import SimRobot
from fawam.sim.rollout import expert_seed, run_expert_episode

SRC = Path(__file__).resolve().parents[1] / "src" / "fawam"
LOOSE = SafetyConfig(max_step_trans_m=1.0, max_step_rot_rad=1.0)  # motion limits out of the way


@pytest.fixture(scope="module")
def env():
    e = make_env("erase_whiteboard", render=False)
    yield e
    e.close()


@pytest.fixture(scope="module")
def expert_plan():
    """The privileged expert's 30 Hz actions on seed 0, the filtered wrench at each action's end
    (a perfect 'prediction') and the 120 Hz filtered wrench of that direct env.step rollout."""
    e = make_env("erase_whiteboard", render=False)
    actions, wrench_end, wrench_120 = [], [], []

    def on_step(obs, a, info):
        if a is not None:
            actions.append(a)
            wrench_end.append(info["wrench_filtered"][-1])
            wrench_120.append(info["wrench_filtered"])

    info = run_expert_episode(e, make_expert("erase_whiteboard", e, seed=expert_seed(0)), 0, on_step=on_step)
    e.close()
    assert info["success"]
    return np.array(actions), np.array(wrench_end), np.concatenate(wrench_120), info


class SleepPolicy:
    """Wraps a policy; each call takes at least `sleep_s` of wall time."""

    def __init__(self, inner, sleep_s):
        self.inner, self.sleep_s = inner, sleep_s

    def reset(self, seed=None):
        self.inner.reset()

    def predict_chunk(self, obs):
        time.sleep(self.sleep_s)
        return self.inner.predict_chunk(obs)


class FixedCorrector:
    """Returns the same residual and gate on every call; records its inputs."""

    def __init__(self, residual, gate):
        self.residual, self.gate = np.asarray(residual, dtype=float), gate
        self.calls = []

    def reset(self):
        self.calls = []

    def step(self, x):
        self.calls.append((x.wrench_window, x.wrench_pred_window, x.chunk_actions, x.chunk_wrenches, x.chunk_step,
                           x.proprio))
        return self.residual.copy(), self.gate


def run(env, policy, corrector=None, safety=None, seed=0, duration_s=10.0, options=None, **cfg):
    cfg.setdefault("record_trace", True)
    with ControlLoop(SimRobot(env), policy, corrector, RuntimeConfig(**cfg), safety) as loop:
        return loop.run(seed=seed, duration_s=duration_s, options=options)


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


# ---- rates -------------------------------------------------------------------------------------

@pytest.mark.parametrize("corrector_hz, calls", [(10.0, 100), (120.0, 1200)])
def test_ten_seconds_are_1200_samples_10_chunks_and_the_corrector_calls(env, corrector_hz, calls):
    r = run(env, ConstantPolicy(env.home_pose), NullCorrector(), corrector_hz=corrector_hz)
    s = r.summary
    assert s["ticks"] == 1200 and s["sim_time_s"] == pytest.approx(10.0)
    assert s["wrench_samples"] == 1200 and s["observations"] == 300
    assert s["chunks"]["requested"] == s["chunks"]["applied"] == 10
    assert [c["t_s"] for c in s["chunks"]["starts"]] == pytest.approx(np.arange(10.0))
    assert s["corrector"]["calls"] == calls and s["corrector"]["skipped"] == 0
    assert len([e for e in r.events if e["event"] == "corrector"]) == calls
    assert len([e for e in r.events if e["event"] == "chunk_arrival"]) == 10
    assert s["safety"] == {} and not s["status"]["done"]


def test_a_shorter_chunk_period_requests_more_chunks(env):
    r = run(env, ConstantPolicy(env.home_pose, chunk_len=15), chunk_len=15, duration_s=3.0, corrector_hz=30.0)
    assert r.summary["chunks"]["applied"] == 6 and r.summary["corrector"]["calls"] == 90


@pytest.mark.parametrize("kw", [{"corrector_hz": 7.0}, {"corrector_hz": 240.0}, {"obs_hz": 25.0},
                                {"chunk_period_s": 0.013}, {"obs_hz": 40.0}])
def test_rates_that_are_not_whole_ticks_are_refused(kw):
    with pytest.raises(ValueError):
        RuntimeConfig(**kw).ticks(120.0)


# ---- chunk timing ----------------------------------------------------------------------------------

def test_latency_aware_mode_starts_each_chunk_after_its_measured_inference_time(env):
    policy = SleepPolicy(ConstantPolicy(env.home_pose), 0.1)
    ideal = run(env, policy, latency_aware=False, duration_s=3.0)
    late = run(env, policy, latency_aware=True, duration_s=3.0)
    for start in ideal.summary["chunks"]["starts"]:
        assert start["t_s"] == start["request_t_s"] and start["start_step"] == 0
        assert start["inference_s"] >= 0.1  # measured, but free in simulated time
    starts = late.summary["chunks"]["starts"]
    assert [s["request_t_s"] for s in starts] == pytest.approx([0.0, 1.0, 2.0])
    for s in starts:
        shift = s["t_s"] - s["request_t_s"]
        assert s["inference_s"] >= 0.1
        assert s["inference_s"] <= shift < s["inference_s"] + 1 / 120 + 1e-9  # the first tick after L
        assert s["start_step"] == int(shift * 30 + 1e-9)                      # spliced at the current step
    # T = 30 chunks at 1 Hz leave nothing to execute while the next one is inferred: the robot holds
    holds = [e for e in late.events if e["event"] == "safety" and e["reason"] == "no_chunk"]
    assert [round(e["t_sim_s"], 6) for e in holds] == [0.0, 1.0, 2.0]


@pytest.mark.parametrize("latency_aware", [False, True])
def test_overlapping_chunks_splice_seamlessly_at_the_current_step(env, latency_aware):
    # A plan whose every 30 Hz step is distinct; T = 40 with a chunk per second, so the previous
    # chunk still runs while the next is inferred. Wherever a chunk arrives, the base command of
    # tick k must be plan step k // 4: the step of the time elapsed since the chunk's observation.
    n = 200
    plan = np.tile(env.home_pose, (n, 1))
    plan[:, 0] += 1e-4 * np.arange(n)
    policy = SleepPolicy(ReplayPolicy(plan, chunk_len=40, stride=30), 0.15)
    r = run(env, policy, safety=LOOSE, chunk_len=40, chunk_period_s=1.0, latency_aware=latency_aware, duration_s=4.0)
    base, k = r.trace["base"], np.arange(len(r.trace["base"]))
    first = 0 if not latency_aware else int(np.ceil(r.summary["chunks"]["starts"][0]["inference_s"] * 120))
    assert np.all(np.isnan(base[:first]))
    assert np.array_equal(base[first:], plan[k[first:] // 4])
    if latency_aware:  # each lands ceil(L * 120) ticks after its request, at that tick's step (4 for L ~ 0.15 s)
        for s in r.summary["chunks"]["starts"]:
            assert s["start_step"] == int(np.ceil(s["inference_s"] * 120)) // 4 >= 4
        assert r.summary["safety"]["no_chunk"]["onsets"] == 1      # only before the first chunk


def test_inference_slower_than_the_chunk_period_defers_requests_and_never_overlaps_them(env):
    # chunks of 15 steps every 0.25 s, but each takes 0.3 s: one request in flight at a time,
    # the next one goes out in the tick the previous one lands
    r = run(env, SleepPolicy(ConstantPolicy(env.home_pose, chunk_len=15), 0.3), chunk_len=15, chunk_period_s=0.25,
            latency_aware=True, duration_s=1.5)
    req = [e for e in r.events if e["event"] == "chunk_request"]
    arr = [e for e in r.events if e["event"] == "chunk_arrival"]
    assert 3 <= len(arr) <= 4 and all(a["status"] == "applied" for a in arr)
    for (q, a), q_next in zip(zip(req, arr), req[1:]):
        assert a["t_sim_s"] - q["t_sim_s"] >= a["inference_s"]
        assert q_next["t_sim_s"] == a["t_sim_s"]
    assert r.summary["chunks"]["deferred_requests"] >= 3
    assert len([e for e in r.events if e["event"] == "chunk_deferred"]) == r.summary["chunks"]["deferred_requests"]


def test_a_chunk_that_arrives_after_its_own_horizon_is_rejected_and_the_robot_holds(env):
    # 6 steps = 0.2 s of actions, 0.3 s to infer: by the time it lands it is over
    policy = SleepPolicy(ConstantPolicy(env.home_pose + [0.01, 0, 0, 0, 0, 0], chunk_len=6), 0.3)
    r = run(env, policy, chunk_len=6, latency_aware=True, duration_s=0.8)
    arr = [e for e in r.events if e["event"] == "chunk_arrival"]
    assert arr and all(a["status"] == "rejected" and a["reason"].startswith("expired") for a in arr)
    assert r.summary["chunks"]["applied"] == 0 and np.all(np.isnan(r.trace["base"]))
    assert np.all(r.trace["command"] == r.trace["command"][0])   # held where the robot started


class WallClockRobot:
    """A pure-Python 'real' robot: wall-clock time, advance() sleeps to the next 1/120 s period,
    the pose follows the command; it never imports the runtime."""

    realtime = True
    wrench_hz = 120.0
    workspace_lo = -np.ones(6)
    workspace_hi = np.ones(6)

    def reset(self, seed=None, options=None):
        self.pose = np.zeros(6)
        self.t0 = time.perf_counter()
        self.next = self.t0
        self.commands = []
        self.thread_ids = set()
        return {}

    def time_s(self):
        return time.perf_counter() - self.t0

    def read_wrench(self):
        class S:
            pass
        s = S()
        s.t_s, s.wrench_filtered, s.wrench_raw = self.time_s(), np.zeros(6), np.zeros(6)
        s.proprio = np.concatenate([self.pose, np.zeros(6)])
        return s

    def observe(self):
        return {"proprio": np.concatenate([self.pose, np.zeros(6)]), "instruction": "x"}

    def command(self, target):
        self.commands.append((self.time_s(), np.array(target)))
        self.thread_ids.add(threading.get_ident())
        self.pose = np.array(target)

    def advance(self):
        self.next += 1 / 120
        time.sleep(max(0.0, self.next - time.perf_counter()))

    def status(self):
        return {"done": False, "success": False, "failure_reason": None}

    def close(self):
        pass


def test_on_a_realtime_robot_the_loop_keeps_commanding_while_a_chunk_is_inferred():
    robot = WallClockRobot()
    pose = np.full(6, 0.1)
    with ControlLoop(robot, SleepPolicy(ConstantPolicy(pose), 0.3), NullCorrector(), RuntimeConfig()) as loop:
        r = loop.run(duration_s=1.0)
    first = r.summary["chunks"]["starts"][0]
    arrival = [e for e in r.events if e["event"] == "chunk_arrival"][0]
    assert 0.3 <= first["t_s"] < 0.5 and first["start_step"] == int((first["t_s"] - arrival["obs_t_s"]) * 30 + 1e-9)
    during = [c for t, c in robot.commands if t < 0.3]
    assert len(during) >= 12                          # ~36 ticks were commanded (held) during inference;
                                                      # a loop that waited for the chunk would send none
    assert all(np.array_equal(c, np.zeros(6)) for c in during)
    assert len(robot.thread_ids) == 1                 # all commands from the loop's thread


# ---- the gate ------------------------------------------------------------------------------------

@pytest.mark.parametrize("gate", [0.8, 0.3, 0.0, float("-inf")])
def test_gate_at_or_below_tau_leaves_the_base_commands_bit_for_bit(env, expert_plan, gate):
    actions, wrench_end, _, _ = expert_plan
    plain = run(env, ReplayPolicy(actions, wrench_end), NullCorrector(), duration_s=5.0)
    rng = np.random.default_rng(0)
    big = rng.normal(0.0, 0.01, (10, 6))
    gated = run(env, ReplayPolicy(actions, wrench_end), FixedCorrector(big, gate), duration_s=5.0)
    a, b = plain.trace, gated.trace
    assert gated.summary["corrector"]["calls"] == 50 and gated.summary["corrector"]["gate_activations"] == 0
    assert np.array_equal(bits(a["command"]), bits(b["command"]))  # what reached the robot
    ok = ~np.isnan(b["base"][:, 0])
    assert np.array_equal(bits(b["executed"][ok]), bits(b["base"][ok]))
    assert gated.summary["status"] == plain.summary["status"]


def test_gate_above_tau_adds_exactly_the_residual_row_of_each_step(env, expert_plan):
    actions, wrench_end, _, _ = expert_plan
    rows = np.zeros((2, 6))
    rows[:, 2] = [0.001, 0.002]                  # H_r = 2 steps; the 10 Hz corrector is called every 3
    r = run(env, ReplayPolicy(actions, wrench_end), FixedCorrector(rows, 0.81), duration_s=4.0)
    tr = r.trace
    calls = [e for e in r.events if e["event"] == "corrector"]
    assert all(e["kappa"] == 1 and e["gate"] == 0.81 for e in calls)
    step_c = {}
    for e in calls:                              # the corrector call that governs each tick
        step_c[round(e["t_sim_s"] * 120)] = (e["chunk"], e["step"])
    current, covered, uncovered = None, 0, 0
    for k in range(len(tr["t_s"])):
        current = step_c.get(k, current)
        j = tr["step"][k] - current[1]
        if tr["chunk_id"][k] == current[0] and 0 <= j < 2:
            assert np.array_equal(tr["executed"][k], tr["base"][k] + rows[j])
            covered += 1
        else:
            assert np.array_equal(bits(tr["executed"][k]), bits(tr["base"][k]))
            uncovered += 1
    assert covered == 320 and uncovered == 160   # 2 of every 3 steps, 4 ticks each, over 4 s


# ---- the command hook ------------------------------------------------------------------------------

class LiftHook:
    """Lifts the command of every 10th action step by 1 mm; records what it was given."""

    def __init__(self):
        self.calls, self.resets = [], 0

    def reset(self):
        self.resets += 1

    def on_command(self, command, state, step):
        self.calls.append((None if command is None else command.copy(), dict(state), step))
        if len(self.calls) % 10:
            return None
        return command + np.array([0, 0, 0.001, 0, 0, 0])


def test_a_hook_replaces_the_command_of_its_step_before_the_safety_layer_and_none_leaves_it(env, expert_plan):
    actions, wrench_end, _, _ = expert_plan
    plain = run(env, ReplayPolicy(actions, wrench_end), NullCorrector(), duration_s=2.0)
    hook = LiftHook()
    rows = np.zeros((10, 6))
    rows[:, 1] = 0.002
    with ControlLoop(SimRobot(env), ReplayPolicy(actions, wrench_end), FixedCorrector(rows, 0.0),
                     RuntimeConfig(record_trace=True), hook=hook) as loop:
        hooked = loop.run(seed=0, duration_s=2.0)
    a, b = plain.trace, hooked.trace
    assert hook.resets == 1 and isinstance(hook, CommandHook)
    assert len(hook.calls) == 60 and hooked.summary["hook"] == {"type": "LiftHook", "calls": 60, "replaced": 6}
    for i, (command, state, step) in enumerate(hook.calls):   # one call per action step, at its first tick
        assert step.tick == 4 * i and step.chunk_step == i % 30 and np.array_equal(step.base, actions[i])
        assert np.array_equal(command, step.base) and state["t_s"] == pytest.approx(i / 30)
        assert step.obs is not None and step.obs["proprio"].shape == (12,)
    lifted = b["hooked"] == 1
    assert lifted.sum() == 24 and np.all(np.flatnonzero(lifted) // 4 % 10 == 9)   # the 10th steps, 4 ticks each
    np.testing.assert_allclose(b["executed"][lifted] - b["base"][lifted], [[0, 0, 0.001, 0, 0, 0]] * 24, atol=1e-12)
    first = np.flatnonzero(lifted)[0]     # identical until the first replacement, then it tells
    assert np.array_equal(bits(a["command"][:first]), bits(b["command"][:first]))
    assert np.array_equal(bits(b["executed"][~lifted]), bits(b["base"][~lifted]))


# ---- what the corrector and the policy see ---------------------------------------------------------

def test_the_corrector_sees_the_measured_window_the_aligned_prediction_and_the_upcoming_chunk(env):
    n = 400
    plan = np.tile(env.home_pose, (n, 1))
    plan[:, 1] += 1e-4 * np.arange(n)
    pred = np.tile(np.arange(n, dtype=float)[:, None], (1, 6))  # W_n = n: predicted at t = (n + 1) / 30
    corr = FixedCorrector(np.zeros((3, 6)), 0.0)
    r = run(env, ReplayPolicy(plan, pred), corr, duration_s=3.0)
    tr, calls = r.trace, corr.calls
    assert len(calls) == 30
    for c, (window, pred_window, actions, wrenches, step, proprio) in enumerate(calls):
        k = 12 * c                               # tick of the call; samples up to t = k / 120 are in
        measured = tr["wrench_filtered"][max(0, k - 60):k]
        assert np.array_equal(window[60 - len(measured):], measured)
        assert window.shape == (60, 6) and not np.any(window[:60 - len(measured)])
        assert step == (k % 120) // 4            # the step in the current chunk, which is handed over whole
        chunk = 30 * (k // 120) + np.arange(30)
        assert np.array_equal(actions, plan[chunk]) and np.array_equal(wrenches, pred[chunk])
        assert not actions.flags.writeable and not wrenches.flags.writeable
        idx = 30 * (k // 120) + np.minimum(np.arange(step, step + 8), 29)   # past its end: its last row
        assert np.array_equal(pad_rows(actions, step, 8), plan[idx]) and np.array_equal(pad_rows(wrenches, step, 8),
                                                                                         pred[idx])
        if k >= 1:
            assert np.array_equal(proprio, tr["proprio"][k - 1])
        # predicted wrench at each window sample's time t: 30 t - 1 once the chunk's first
        # prediction time has passed (linear between the 30 Hz predictions)
        t = tr["sample_t_s"][max(0, k - 60):k]
        chunk_t0 = np.floor(t - 1e-9)           # the chunk (1 s) active when the sample was taken
        expect = np.maximum(30 * t - 1, 30 * chunk_t0)
        assert np.allclose(pred_window[60 - len(t):, 0], expect, atol=1e-6)


def test_the_policy_gets_the_runtime_wrench_window_which_equals_the_env_history(env):
    seen = []

    class Spy(ConstantPolicy):
        def predict_chunk(self, obs):
            seen.append((obs["wrench"].copy(), env.observation()["wrench"].copy()))
            return super().predict_chunk(obs)

    plan_pose = env.home_pose.copy()
    plan_pose[2] -= 0.05
    run(env, Spy(plan_pose), duration_s=3.0)
    assert len(seen) == 3
    for ours, env_hist in seen:
        assert ours.dtype == np.float32 and ours.shape == (60, 6)
        assert np.array_equal(ours, env_hist)


def test_replaying_the_expert_through_the_runtime_reproduces_env_step_exactly(env, expert_plan):
    actions, wrench_end, wrench_120, info = expert_plan
    r = run(env, ReplayPolicy(actions, wrench_end), NullCorrector(), safety=LOOSE, duration_s=None)
    n = len(r.trace["wrench_filtered"])
    assert r.summary["status"]["success"] and r.summary["status"]["t_s"] == info["t_s"]
    assert np.array_equal(r.trace["wrench_filtered"], wrench_120[:n])
    # with the default motion limits the first 9 cm move is ramped, the task still succeeds
    r2 = run(env, ReplayPolicy(actions, wrench_end), NullCorrector(), duration_s=None)
    assert r2.summary["status"]["success"] and r2.summary["safety"]["step_limit"]["onsets"] >= 1


# ---- log ----------------------------------------------------------------------------------------

def test_each_rollout_writes_an_event_log_and_a_summary(env, expert_plan, tmp_path):
    actions, wrench_end, _, _ = expert_plan
    rows = np.zeros((3, 6))
    rows[:, 2] = 0.001
    with ControlLoop(SimRobot(env), SleepPolicy(ReplayPolicy(actions, wrench_end), 0.02), FixedCorrector(rows, 0.9),
                     RuntimeConfig(latency_aware=True)) as loop:
        r = loop.run(seed=0, duration_s=2.0, log_dir=tmp_path / "run", meta={"note": "test"})
    lines = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    events = [json.loads(x) for x in lines]
    assert events == read_events(tmp_path / "run" / "events.jsonl") and len(events) == len(r.events)
    kinds = [e["event"] for e in events]
    assert kinds[0] == "rollout_start" and kinds[-1] == "rollout_end"
    req = [e for e in events if e["event"] == "chunk_request"]
    arr = [e for e in events if e["event"] == "chunk_arrival"]
    assert len(req) == len(arr) == 2
    for e in req + arr:
        assert {"t_sim_s", "t_wall_s", "id"} <= set(e)
    assert all(a["t_sim_s"] >= q["t_sim_s"] + a["inference_s"] for q, a in zip(req, arr))
    corr = [e for e in events if e["event"] == "corrector"]
    assert corr and all({"gate", "kappa", "residual_norm", "call_s"} <= set(e) for e in corr)
    assert corr[0]["residual_norm"] == pytest.approx(np.sqrt(3) * 0.001)
    assert any(e["event"] == "safety" and e["reason"] == "no_chunk" for e in events)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["corrector"]["calls"] == len(corr) and summary["chunks"]["applied"] == 2
    assert summary["meta"] == {"note": "test"} and events[-1]["status"] == summary["status"]


# ---- the house ------------------------------------------------------------------------------------

def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_the_runtime_talks_to_a_robot_interface_the_simulator_fits_without_importing_it(env):
    for f in (SRC / "runtime").glob("*.py"):
        bad = [m for m in _imports(f) if m.startswith(("fawam.sim", "fawam.models", "fawam.train", "fawam.eval",
                                                       "torch", "mujoco"))]
        assert not bad, f"{f.name} imports {bad}"
    assert not [m for m in _imports(SRC / "sim" / "robot_io.py") if m.startswith("fawam.runtime")]
    assert isinstance(SimRobot(env), Robot) and isinstance(WallClockRobot(), Robot)
    assert isinstance(NullCorrector(), Corrector) and isinstance(ConstantPolicy(np.zeros(6)), ChunkPolicy)


def test_the_simulators_sample_has_the_runtimes_sample_fields_one_for_one():
    import dataclasses

    from fawam.runtime.robot import WrenchSample
    from fawam.sim import robot_io

    assert [(f.name, f.type) for f in dataclasses.fields(robot_io.WrenchSample)] == \
        [(f.name, f.type) for f in dataclasses.fields(WrenchSample)]


# ---- splice blending (a variant) -------------------------------------------------------------------

class Alternating:
    """Chunks that hold pose A, then B, then A ...: a jump at every splice."""

    def __init__(self, a, b):
        self.poses, self.calls = (np.asarray(a, float), np.asarray(b, float)), 0

    def reset(self, seed=None):
        self.calls = 0

    def predict_chunk(self, obs):
        pose = self.poses[self.calls % 2]
        self.calls += 1
        return np.tile(pose, (30, 1)), None


def test_splice_blending_fades_a_new_chunk_in_from_the_last_command(env):
    a = env.home_pose
    b = a + np.array([0.0, 0.0, -0.03, 0, 0, 0])
    plain = run(env, Alternating(a, b), safety=LOOSE, duration_s=2.5)
    blended = run(env, Alternating(a, b), safety=LOOSE, duration_s=2.5, splice_blend_steps=6)
    t, base0, base1 = (np.array(plain.trace["t_s"]), np.array(plain.trace["base"]),
                       np.array(blended.trace["base"]))
    first = int(np.argmax(t >= 1.0 - 1e-9))           # first tick of the second chunk
    assert np.allclose(base0[first], b) and np.allclose(base0[first - 1], a)    # a 3 cm jump
    assert np.allclose(base1[first], a)                                          # starts where it was
    step_z = np.diff(base1[first - 1:first + 4 * 7, 2])
    assert np.all(step_z <= 1e-12) and np.abs(step_z).max() <= 0.03 / 6 + 1e-9  # fades in over 6 steps
    assert np.allclose(base1[first + 4 * 6:first + 4 * 30], b)                  # then the chunk's own pose
    assert np.allclose(base1[:first], base0[:first])                             # nothing before the splice


def test_splice_blend_steps_must_be_a_whole_number():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="splice_blend_steps"):
            RuntimeConfig(splice_blend_steps=bad).validate()
