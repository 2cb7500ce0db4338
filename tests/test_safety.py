"""The safety layer: what reaches the robot is always finite and in bounds; bad or stale sensing
holds; too much force backs the tool off within 50 ms; every trigger is logged with its reason."""

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fawam.runtime import ConstantPolicy, ControlLoop, ReplayPolicy, RuntimeConfig, SafetyConfig, SafetyLayer
from fawam.runtime.safety import check_chunk, check_residual
from fawam.sim import make_env
from fawam.sim.robot_io import SimRobot
from fawam.suite import rotation_matrix

LO, HI = -np.array([0.3, 0.3, 0.3, 0.5, 0.5, 0.5]), np.array([0.3, 0.3, 0.4, 0.5, 0.5, 0.5])
FLAT = {"variation": {"inclination_rad": 0.0, "height_m": 0.0}}
HZ = 120.0

_ENV = {}


def whiteboard():
    if "env" not in _ENV:
        _ENV["env"] = make_env("erase_whiteboard", render=False, suite_version="v0")
    return _ENV["env"]


@dataclass
class S:
    t_s: float
    wrench_filtered: np.ndarray
    wrench_raw: np.ndarray
    proprio: np.ndarray


def sample(t, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), pose=(0.0, 0.0, 0.2, 0.0, 0.0, 0.0)):
    w = np.array([*force, *torque], dtype=float)
    return S(t, w, w.copy(), np.concatenate([np.asarray(pose, float), np.zeros(6)]))


def layer(**cfg):
    events = []
    sl = SafetyLayer(SafetyConfig(**cfg), LO, HI, emit=lambda kind, **f: events.append({"event": kind, **f}))
    return sl, events


# ---- unit behaviour ---------------------------------------------------------------------------

def test_a_jump_is_spread_over_ticks_at_the_step_limit_and_lands_on_the_target():
    sl, events = layer()
    pose = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    target = pose + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.2])
    out = []
    for k in range(40):
        sl.ingest(sample(k / HZ, pose=pose))
        out.append(sl.filter(target, k / HZ))
    out = np.array(out)
    steps = np.diff(np.vstack([pose, out]), axis=0)
    assert np.all(np.linalg.norm(steps[:, :3], axis=1) <= 0.004 + 1e-12)
    assert np.all(np.linalg.norm(steps[:, 3:], axis=1) <= 0.02 + 1e-12)
    assert np.allclose(out[25], target) and np.allclose(out[-1], target)  # 0.1 m / 4 mm = 25 ticks
    assert [e["reason"] for e in events if e["event"] == "safety"] == ["step_limit"]
    assert [e["reason"] for e in events if e["event"] == "safety_clear"] == ["step_limit"]


def test_commands_outside_the_workspace_are_clipped_and_logged():
    sl, events = layer(max_step_trans_m=10.0, max_step_rot_rad=10.0)
    sl.ingest(sample(0.0))
    out = sl.filter(np.array([5.0, -5.0, 0.1, 2.0, 0.0, -9.0]), 0.0)
    assert np.array_equal(out, [0.3, -0.3, 0.1, 0.5, 0.0, -0.5])
    assert events[0]["reason"] == "workspace" and events[0]["response"] == "clip"


@pytest.mark.parametrize("bad, reason", [
    (np.array([0.0, np.nan, 0.2, 0, 0, 0]), "command_nonfinite"),
    (np.array([0.0, 0.0, np.inf, 0, 0, 0]), "command_nonfinite"),
    (np.zeros(5), "command_malformed"),
    ("not a pose", "command_malformed"),
    (None, "no_chunk"),
])
def test_a_bad_or_missing_command_holds_the_last_one(bad, reason):
    sl, events = layer()
    sl.ingest(sample(0.0))
    first = sl.filter(np.array([0.001, 0.0, 0.2, 0, 0, 0]), 0.0)
    sl.ingest(sample(1 / HZ))
    held = sl.filter(bad, 1 / HZ)
    assert np.array_equal(held, first)
    assert events[-1]["reason"] == reason and events[-1]["response"] == "hold"


@pytest.mark.parametrize("field, value, reason", [
    ("wrench_filtered", np.array([np.nan, 0, 0, 0, 0, 0]), "wrench_nonfinite"),
    ("wrench_raw", np.array([0, 0, np.inf, 0, 0, 0]), "wrench_nonfinite"),
    ("wrench_filtered", np.zeros(3), "sample_malformed"),
    ("proprio", np.full(12, np.nan), "sample_malformed"),
    ("t_s", float("nan"), "sample_malformed"),
])
def test_a_bad_sample_holds_at_once_and_following_resumes_when_it_clears(field, value, reason):
    sl, events = layer()
    sl.ingest(sample(0.0))
    first = sl.filter(np.array([0.001, 0.0, 0.2, 0, 0, 0]), 0.0)
    bad = sample(1 / HZ)
    setattr(bad, field, value)
    sl.ingest(bad)
    assert np.array_equal(sl.filter(np.array([0.002, 0.0, 0.2, 0, 0, 0]), 1 / HZ), first)
    assert events[-1] == {"event": "safety", "reason": reason, "response": "hold"}
    assert not sl.wrench_ok(1 / HZ)
    sl.ingest(sample(2 / HZ))
    assert sl.filter(np.array([0.002, 0.0, 0.2, 0, 0, 0]), 2 / HZ)[0] == 0.002
    assert events[-1] == {"event": "safety_clear", "reason": reason, "ticks": 1}


def test_no_new_sample_for_50_ms_holds_until_samples_come_again():
    sl, events = layer()
    pose = np.array([0.0, 0.0, 0.2, 0, 0, 0])
    frozen = sample(0.0, pose=pose)
    out = []
    for k in range(12):                                 # the same sample again and again
        sl.ingest(frozen)
        out.append(sl.filter(pose + [0.001 * (k + 1), 0, 0, 0, 0, 0], k / HZ)[0])
    # 6 ticks = 50 ms after the last new sample the command stops following
    assert out[:6] == pytest.approx([0.001 * (k + 1) for k in range(6)]) and out[6:] == [out[5]] * 6
    stale = [e for e in events if e.get("reason") == "wrench_stale"]
    assert stale[0]["response"] == "hold" and stale[0]["age_s"] == pytest.approx(0.05)
    sl.ingest(sample(12 / HZ, pose=pose))
    assert sl.filter(pose + [0.02, 0, 0, 0, 0, 0], 12 / HZ)[0] > out[5]


def test_too_much_force_backs_off_along_the_measured_force_in_the_world_frame():
    sl, events = layer(max_force_n=20.0)
    pose = np.array([0.05, 0.0, 0.2, 0.5, -0.2, 0.1])  # a tilted wrist: sensor z is not world z
    R = rotation_matrix(pose[3:])
    assert abs(R[2, 2]) < 0.9
    sl.ingest(sample(0.0, pose=pose))
    sl.filter(pose, 0.0)
    sl.ingest(sample(1 / HZ, force=(0.0, 0.0, 25.0), pose=pose))
    out = sl.filter(pose - [0, 0, 0.01, 0, 0, 0], 1 / HZ)   # the policy keeps pushing
    expect = pose.copy()
    expect[:3] += 0.01 * R @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(out, expect)
    trip = [e for e in events if e.get("reason") == "wrench_limit"]
    assert len(trip) == 1 and trip[0]["response"] == "backoff" and trip[0]["force_n"] == 25.0
    # held for 0.25 s although the force reading has gone and the policy still pushes
    for k in range(2, 31):
        sl.ingest(sample(k / HZ, pose=pose))
        assert np.array_equal(sl.filter(pose - [0, 0, 0.01, 0, 0, 0], k / HZ), out)
    # then the approach back against that force is slow (0.5 mm per tick), sideways motion is not
    n = R @ [0, 0, 1.0]
    wanted = -0.003 * n + [0.002, 0, 0]                  # back towards the board and sideways
    sl.ingest(sample(32 / HZ, pose=pose))
    d = sl.filter(out + np.concatenate([wanted, np.zeros(3)]), 32 / HZ)[:3] - out[:3]
    assert -d @ n == pytest.approx(0.0005)
    assert np.allclose(d - (d @ n) * n, wanted - (wanted @ n) * n)


def test_torque_above_its_limit_also_trips():
    sl, events = layer(max_torque_nm=2.0)
    sl.ingest(sample(0.0, force=(0.0, 0.0, 5.0), torque=(2.5, 0.0, 0.0)))
    out = sl.filter(np.zeros(6), 0.0)
    assert out[2] == pytest.approx(0.21) and events[-1]["reason"] == "wrench_limit"


def test_residuals_are_capped_per_step_keeping_their_direction():
    sl, _ = layer()
    r = np.array([[0.09, 0.12, 0.0, 0.0, 0.0, 0.3], [0.001, 0, 0, 0.01, 0, 0]])   # 0.15 m: over the cap
    capped, was = sl.cap_residual(r)
    cap = sl.config.max_residual_trans_m / 0.15
    assert was and np.allclose(capped[0], [0.09 * cap, 0.12 * cap, 0, 0, 0, 0.1]) and np.array_equal(capped[1], r[1])
    assert not sl.cap_residual(r[1:])[1]


def test_in_contact_a_residual_may_back_off_further_than_it_may_push():
    sl, _ = layer()
    sl.ingest(sample(0.0, force=(0.0, 0.0, 10.0)))          # the surface pushes the tool up (+z), 10 N
    back = np.array([[0.0, 0.0, 0.12, 0, 0, 0], [0.0, 0.0, 0.3, 0, 0, 0]])   # up: away from the surface
    capped, was = sl.cap_residual(back)
    assert np.allclose(capped[0], back[0]) and capped[1, 2] == pytest.approx(sl.config.max_residual_retreat_m) and was
    push = np.array([[0.0, 0.0, -0.12, 0, 0, 0]])            # down: into the surface keeps the 6.6 cm cap
    assert sl.cap_residual(push)[0][0, 2] == pytest.approx(-sl.config.max_residual_trans_m)
    mixed = np.array([[0.1, 0.0, 0.12, 0, 0, 0]])            # the sideways part keeps the cap, the retreat its own
    out = sl.cap_residual(mixed)[0][0]
    assert out[0] == pytest.approx(sl.config.max_residual_trans_m) and out[2] == pytest.approx(0.12)
    sl2, _ = layer()
    sl2.ingest(sample(0.0, force=(0.0, 0.0, 1.0)))           # below retreat_min_force_n: no contact to back off from
    assert sl2.cap_residual(back[:1])[0][0, 2] == pytest.approx(sl2.config.max_residual_trans_m)


@pytest.mark.parametrize("actions, wrenches, ok, wrench_kept", [
    (np.zeros((30, 6)), np.zeros((30, 6)), True, True),
    (np.zeros((30, 6)), None, True, False),
    (np.zeros((30, 6)), np.full((30, 6), np.nan), True, False),
    (np.zeros((30, 6)), np.zeros((29, 6)), True, False),
    (np.full((30, 6), np.inf), None, False, False),
    (np.zeros((30, 5)), None, False, False),
    (np.zeros(6), None, False, False),
    (np.zeros((0, 6)), None, False, False),
    ([["a"] * 6], None, False, False),
])
def test_chunks_that_are_not_finite_t_by_6_arrays_are_rejected(actions, wrenches, ok, wrench_kept):
    a, w, _ = check_chunk(actions, wrenches)
    assert (a is not None) == ok and (w is not None) == wrench_kept


@pytest.mark.parametrize("out, ok", [((np.zeros((3, 6)), 0.5), True), ((np.zeros((3, 6)), float("nan")), False),
                                     ((np.full((3, 6), np.nan), 0.9), False), ((np.zeros(6), 0.9), False),
                                     (None, False), ((np.zeros((3, 6)),), False), ((np.zeros((3, 6)), "x"), False)])
def test_corrector_outputs_that_are_not_a_finite_residual_and_gate_are_rejected(out, ok):
    assert (check_residual(out)[2] is None) == ok


# ---- property: nothing bad ever leaves the layer ---------------------------------------------------

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.floats(-1e9, 1e9), st.sampled_from([0.0, -0.0, 1e300, -1e300]))
vec6 = st.lists(floats, min_size=6, max_size=6).map(np.array)
proposals = st.one_of(st.none(), vec6, st.lists(floats, min_size=0, max_size=8), st.text(max_size=3),
                      st.lists(st.floats(-0.6, 0.6), min_size=6, max_size=6).map(np.array))
samples = st.one_of(  # "ok": forces that sometimes trip the 35 N limit, torques that never do
    st.builds(lambda f, q, p: ("ok", f + q, p), st.lists(st.floats(-30, 30), min_size=3, max_size=3),
              st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3), st.lists(st.floats(-1, 1), min_size=6, max_size=6)),
    st.builds(lambda p: ("ok", [0.0] * 6, p), st.lists(st.floats(-1, 1), min_size=6, max_size=6)),
    st.builds(lambda f, p: ("any", f, p), st.lists(floats, min_size=6, max_size=6),
              st.lists(floats, min_size=6, max_size=6)),
    st.just(("stale", None, None)), st.just(("none", None, None)), st.just(("short", None, None)))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(samples, proposals), min_size=1, max_size=40))
def test_property_whatever_comes_in_the_command_is_finite_in_bounds_and_rate_limited(seq):
    sl, events = layer()
    prev, last_sample = None, None
    for k, ((kind, f, p), proposal) in enumerate(seq):
        t = k / HZ
        if kind == "stale" and last_sample is not None:
            s = last_sample
        elif kind in ("none", "stale"):
            s = None
        elif kind == "short":
            s = S(t, np.zeros(3), np.zeros(6), np.zeros(12))
        else:
            s = S(t, np.array(f), np.array(f), np.concatenate([np.array(p), np.zeros(6)]))
            last_sample = s
        trips_before = sl.counts["wrench_limit"]["onsets"]
        sl.ingest(s)
        out = sl.filter(proposal, t)
        if out is None:
            continue
        assert out.shape == (6,) and out.dtype == np.float64
        assert np.all(np.isfinite(out)) and np.all(out >= LO) and np.all(out <= HI)
        tripped = sl.counts["wrench_limit"]["onsets"] > trips_before
        if prev is not None and not tripped:
            assert np.linalg.norm(out[:3] - prev[:3]) <= 0.004 + 1e-9
            assert np.linalg.norm(out[3:] - prev[3:]) <= 0.02 + 1e-9
        prev = out
    assert all(e["reason"] in sl.counts for e in events)


# ---- in the simulator -------------------------------------------------------------------------------

class Tap:
    """Wraps a robot: records what reaches it (and checks it), optionally corrupts what it reads."""

    def __init__(self, inner, corrupt_sample=None, corrupt_obs=None):
        self.inner, self.corrupt_sample, self.corrupt_obs = inner, corrupt_sample, corrupt_obs
        self.realtime, self.wrench_hz = inner.realtime, inner.wrench_hz
        self.workspace_lo, self.workspace_hi = inner.workspace_lo, inner.workspace_hi
        self.sent, self.truth = [], []
        self.tick = 0

    def reset(self, seed=None, options=None):
        self.sent, self.truth, self.tick = [], [], 0
        return self.inner.reset(seed=seed, options=options)

    def time_s(self):
        return self.inner.time_s()

    def read_wrench(self):
        s = self.inner.read_wrench()
        return self.corrupt_sample(self.tick, s) if self.corrupt_sample else s

    def observe(self):
        o = self.inner.observe()
        return self.corrupt_obs(self.tick, o) if self.corrupt_obs else o

    def command(self, target):
        assert isinstance(target, np.ndarray) and target.shape == (6,), target
        assert np.all(np.isfinite(target)), target
        assert np.all(target >= self.workspace_lo) and np.all(target <= self.workspace_hi), target
        self.sent.append((self.tick, target.copy()))
        self.inner.command(target)

    def advance(self):
        self.inner.advance()
        self.tick += 1
        self.truth.append((self.inner.env.tool_pose(), self.inner.status()["contact_force_n"]))

    def status(self):
        return self.inner.status()

    def close(self):
        pass


def run_tap(tap, policy, corrector=None, duration_s=2.0, options=FLAT, safety=None, **cfg):
    cfg.setdefault("record_trace", True)
    with ControlLoop(tap, policy, corrector, RuntimeConfig(**cfg), safety) as loop:
        return loop.run(seed=0, duration_s=duration_s, options=options)


def free_air_sweep(env, n=300):
    plan = np.tile(env.home_pose, (n, 1))
    plan[:, 0] += 0.05 * np.arange(n) / 30      # 5 cm/s along x, in free air
    return ReplayPolicy(plan), plan


@pytest.mark.parametrize("inclination_rad", [0.0, 0.2])
def test_pressing_into_the_board_above_the_force_limit_backs_the_tool_off_within_50_ms(inclination_rad):
    env = whiteboard()
    n = 300                                     # a plan that descends at 10 cm/s to 9 cm below the board
    plan = np.tile(env.home_pose, (n, 1))
    plan[:, 2] = np.maximum(env.home_pose[2] - 0.1 * np.arange(1, n + 1) / 30, env.workspace_lo[2])
    tap = Tap(SimRobot(env))
    options = {"variation": {"inclination_rad": inclination_rad, "height_m": 0.0}}
    r = run_tap(tap, ReplayPolicy(plan), duration_s=3.0, options=options, safety=SafetyConfig(max_force_n=20.0))
    tr = r.trace
    force = np.linalg.norm(tr["wrench_filtered"][:, :3], axis=1)
    k = int(np.argmax(force > 20.0))            # tick whose sample first exceeds the limit
    t_exceed = tr["sample_t_s"][k]
    assert force[k] > 20.0 and t_exceed > 0.5
    trips = [e for e in r.events if e["event"] == "safety" and e["reason"] == "wrench_limit"]
    assert trips[0]["t_sim_s"] == pytest.approx(t_exceed) and trips[0]["response"] == "backoff"
    # the tool itself (true pose) moves away from the board along the measured force direction
    direction = np.array(trips[0]["direction_world"])
    assert direction[2] > 0.9
    pos = np.array([p[:3] for p, _ in tap.truth])
    away = (pos - pos[k]) @ direction           # pos[j] is the pose at sample_t_s[j]
    within = (tr["sample_t_s"] > t_exceed) & (tr["sample_t_s"] <= t_exceed + 0.05 + 1e-9)
    assert away[within].max() > 0.003           # > 3 mm away inside 50 ms
    first_away = tr["sample_t_s"][k + np.argmax(away[k:] > 0.0005)] - t_exceed
    assert 0 < first_away <= 0.02
    contact = np.array([c for _, c in tap.truth])
    assert contact[within][-1] < 1.0            # off the board by then
    assert r.summary["status"]["failure_reason"] is None and contact.max() < 40.0  # never over-pressed or jammed


def test_a_nan_wrench_holds_the_last_command_with_the_reason_logged():
    env = whiteboard()
    bad_ticks = range(100, 130)

    def nan_sample(tick, s):
        if tick in bad_ticks:
            return type(s)(s.t_s, np.full(6, np.nan), s.wrench_raw, s.proprio)
        return s

    tap = Tap(SimRobot(env), corrupt_sample=nan_sample)
    policy, plan = free_air_sweep(env)
    r = run_tap(tap, policy, duration_s=2.0)
    sent = dict(tap.sent)
    # the samples read after ticks 99..128 are NaN: ticks 100..129 send the command of tick 99
    assert all(np.array_equal(sent[t], plan[t // 4]) for t in range(100))
    assert all(np.array_equal(sent[t], sent[99]) for t in range(100, 130))
    assert sent[130][0] > sent[99][0]
    holds = [e for e in r.events if e["event"] == "safety" and e["reason"] == "wrench_nonfinite"]
    assert len(holds) == 1 and holds[0]["response"] == "hold" and holds[0]["t_sim_s"] == pytest.approx(100 / 120)
    clear = [e for e in r.events if e["event"] == "safety_clear" and e["reason"] == "wrench_nonfinite"]
    assert clear[0]["ticks"] == 30
    assert r.summary["safety"]["wrench_nonfinite"] == {"onsets": 1, "ticks": 30}
    assert r.summary["wrench_samples"] == 240 - 30  # the NaN samples never entered the window


def test_a_stale_wrench_holds_after_50_ms_with_the_reason_logged():
    env = whiteboard()
    frozen = {}

    def freeze(tick, s):
        if 100 <= tick < 150:
            return frozen.setdefault("s", s)   # the sample of tick 100, again and again
        return s

    tap = Tap(SimRobot(env), corrupt_sample=freeze)
    policy, plan = free_air_sweep(env)
    r = run_tap(tap, policy, duration_s=2.0)
    sent = dict(tap.sent)
    # last new sample at t = 100/120 (read after tick 99); ticks 100..105 (< 50 ms) follow the
    # policy, 106..149 hold; the sample read after tick 149 is new again
    assert all(np.array_equal(sent[t], plan[t // 4]) for t in range(106))
    assert sent[105][0] > sent[103][0]
    assert all(np.array_equal(sent[t], sent[105]) for t in range(106, 150))
    assert sent[150][0] > sent[105][0]
    stale = [e for e in r.events if e["event"] == "safety" and e["reason"] == "wrench_stale"]
    assert len(stale) == 1 and stale[0]["t_sim_s"] == pytest.approx(106 / 120)
    assert stale[0]["age_s"] == pytest.approx(0.05, abs=1e-6)
    assert r.summary["safety"]["wrench_stale"]["ticks"] == 44


def test_a_missing_chunk_holds_until_the_next_one_arrives():
    env = whiteboard()

    class FailsOnce(ConstantPolicy):
        def predict_chunk(self, obs):
            out = super().predict_chunk(obs)
            if self.calls == 2:
                raise RuntimeError("model fell over")
            return out[0] + [0.0, 0.001 * self.calls, 0, 0, 0, 0], None

    tap = Tap(SimRobot(env))
    r = run_tap(tap, FailsOnce(env.home_pose), duration_s=3.0)
    rejected = [e for e in r.events if e["event"] == "chunk_arrival" and e["status"] == "rejected"]
    assert len(rejected) == 1 and "model fell over" in rejected[0]["reason"]
    holds = [e for e in r.events if e["event"] == "safety" and e["reason"] == "no_chunk"]
    assert len(holds) == 1 and holds[0]["t_sim_s"] == pytest.approx(1.0)
    sent = dict(tap.sent)
    assert all(np.array_equal(sent[t], sent[119]) for t in range(120, 240))
    assert sent[240][1] > sent[119][1]


# ---- property: random bad observations and outputs never reach the robot ---------------------------------

bad_arrays = st.one_of(
    st.just(None), st.just("garbage"), st.just(np.zeros((30, 5))), st.just(np.zeros(6)), st.just(np.zeros((0, 6))),
    st.builds(lambda v, n: np.full((n, 6), v), floats, st.integers(1, 40)),
    st.builds(lambda seed, scale: np.random.default_rng(seed).normal(0, scale, (30, 6)),
              st.integers(0, 2**16), st.sampled_from([0.01, 1.0, 1e6, 1e300])),
    st.builds(lambda seed: np.where(np.random.default_rng(seed).random((30, 6)) < 0.1, np.nan, 0.1),
              st.integers(0, 2**16)))
policy_outputs = st.one_of(st.tuples(bad_arrays, bad_arrays), st.just("raise"), st.just(None), bad_arrays)
corrector_outputs = st.one_of(st.tuples(bad_arrays, floats), st.just("raise"), st.just(None),
                              st.tuples(st.just(np.full((3, 6), 0.5)), st.just(0.99)))
sample_faults = st.sampled_from(["ok", "nan", "inf", "huge_force", "short", "none", "stale", "nan_pose", "huge_pose",
                                 "bad_time"])
obs_faults = st.sampled_from(["ok", "nan_proprio", "no_images", "not_a_dict", "raise", "wrong_wrench"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(outs=st.lists(policy_outputs, min_size=1, max_size=6), corr=st.lists(corrector_outputs, min_size=1, max_size=6),
       faults=st.lists(sample_faults, min_size=1, max_size=12), obs_f=st.lists(obs_faults, min_size=1, max_size=6),
       step_m=st.sampled_from([0.004, 0.05]))
def test_property_bad_observations_and_outputs_never_reach_the_robot(outs, corr, faults, obs_f, step_m):
    env = whiteboard()
    state = {"stale": None}

    def bad_sample(tick, s):
        f = faults[(tick // 5) % len(faults)]   # each fault lasts 5 ticks
        W = type(s)
        if f == "nan":
            return W(s.t_s, np.full(6, np.nan), s.wrench_raw, s.proprio)
        if f == "inf":
            return W(s.t_s, s.wrench_filtered, np.full(6, np.inf), s.proprio)
        if f == "huge_force":
            return W(s.t_s, np.full(6, 1e12), s.wrench_raw, s.proprio)
        if f == "short":
            return W(s.t_s, s.wrench_filtered[:4], s.wrench_raw, s.proprio)
        if f == "none":
            return None
        if f == "stale":
            state["stale"] = state["stale"] or s
            return state["stale"]
        if f == "nan_pose":
            return W(s.t_s, s.wrench_filtered, s.wrench_raw, np.full(12, np.nan))
        if f == "huge_pose":
            return W(s.t_s, s.wrench_filtered, s.wrench_raw, np.full(12, 1e9))
        if f == "bad_time":
            return W(float("inf"), s.wrench_filtered, s.wrench_raw, s.proprio)
        return s

    def bad_obs(tick, o):
        f = obs_f[(tick // 4) % len(obs_f)]
        if f == "raise":
            raise OSError("camera unplugged")
        if f == "not_a_dict":
            return [1, 2, 3]
        o = dict(o)
        if f == "nan_proprio":
            o["proprio"] = np.full(12, np.nan, np.float32)
        elif f == "no_images":
            o.pop("images", None)
        elif f == "wrong_wrench":
            o["wrench"] = np.zeros((3, 3))
        return o

    class BadPolicy:
        calls = 0

        def predict_chunk(self, obs):
            out = outs[self.calls % len(outs)]
            self.calls += 1
            if isinstance(out, str) and out == "raise":
                raise ValueError("bad observation")
            return out

    class BadCorrector:
        preview_steps, calls = 5, 0

        def reset(self):
            pass

        def step(self, *args):
            out = corr[self.calls % len(corr)]
            self.calls += 1
            if isinstance(out, str) and out == "raise":
                raise FloatingPointError("corrector blew up")
            return out

    tap = Tap(SimRobot(env), corrupt_sample=bad_sample, corrupt_obs=bad_obs)
    # 5 cm per tick (or the default 4 mm) so that out-of-bounds targets are within reach in 0.4 s
    r = run_tap(tap, BadPolicy(), BadCorrector(), duration_s=0.4, chunk_len=3, corrector_hz=30.0, tau=-1.0,
                record_trace=False, safety=SafetyConfig(max_step_trans_m=step_m))
    # Tap.command asserted every command: finite, [6], in bounds. Once the pose was known (a valid
    # first sample) every tick sends one (a hold repeats the last); before, nothing is sent.
    if faults[0] in ("ok", "stale", "huge_force", "huge_pose"):
        assert len(tap.sent) == r.summary["ticks"] > 0
    for reason in r.summary["safety"]:
        assert reason in SafetyLayer(SafetyConfig(), LO, HI).counts
