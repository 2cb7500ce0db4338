"""The simulated intervention operator: it reacts to abnormal contact after its human delay and
not before, corrects smoothly, lets go once the policy alone is fine again, labels exactly its
own commands, and on the scripted noisy policy turns most failures into successes; the
intervention collection records all of it and resumes."""

from __future__ import annotations

import numpy as np
import pytest

from fawam.collect.interventions import collect_interventions, run_intervention_episode
from fawam.data import EpisodeStore
from fawam.policies.load import load_policy
from fawam.runtime import ControlLoop, RuntimeConfig
from fawam.sim import make_env
from fawam.sim.operator import EASING, HOLDING, IDLE, InterventionOperator, OperatorConfig, operator_seed
from fawam.sim.robot_io import SimRobot
from fawam.sim.tasks.peel_cucumber import TOOL_LEN_M

DT = 1 / 30


class PressThenLift:
    """A constructed base policy on Peel Cucumber, from the true geometry: come down slowly onto
    the cucumber, press 8 N's worth of depth (inside the band) while stroking, lift the command by
    that plus 4 mm over [t_lift, t_lower) (contact is lost: the tool hovers 4 mm above the skin), then
    lower it again over 0.5 s. A chunk policy of one step per chunk (the operator sees commands),
    run with a chunk every 30 Hz step."""

    def __init__(self, env, t_lift=2.5, t_lower=4.5):
        self.env, self.t_lift, self.t_lower = env, t_lift, t_lower
        self.press_m = 8.0 / env.press_stiffness_n_per_m
        self.lift_m = self.press_m + 0.004

    def reset(self):
        g = self.env.geometry()
        self.press_z = g["top_center"][2] + TOOL_LEN_M - self.press_m
        self.x0, self.z = -0.05, self.env.tool_pose()[2]

    def predict_chunk(self, obs):
        t = self.env.t_s
        speed = 0.1 if self.z > self.press_z + 0.01 else 0.02    # down fast, the last centimetre at 2 cm/s
        self.z = max(self.press_z, self.z - speed * DT)          # then hold the press depth
        lift = 0.0
        if self.t_lift <= t < self.t_lower:
            lift = self.lift_m
        elif self.t_lower <= t < self.t_lower + 0.5:
            lift = self.lift_m * (1 - (t - self.t_lower) / 0.5)
        s = (0.03 * max(0.0, t - 1.5)) % 0.1                     # stroke back and forth at 3 cm/s
        x = self.x0 + (s if s < 0.05 else 0.1 - s)
        a = np.array([[x, 0.0, self.z + lift, 0.0, 0.0, 0.0]])
        return a, np.zeros((1, 6))


def _rollout(policy_factory, time_limit_s=7.0, seed=3, config=None):
    """Per 30 Hz step of a recorded intervention episode: its streams and the true contact force at its ticks."""
    env = make_env("peel_cucumber", render=False, time_limit_s=time_limit_s, suite_version="v0")
    op = InterventionOperator(env, config, seed=operator_seed(seed))
    ep, _ = run_intervention_episode(env, policy_factory(env), seed, op, config=RuntimeConfig(chunk_len=1))
    f, force = ep["streams"]["frames"], ep["streams"]["wrench"]["contact_force_n"]
    keys = ("base_action", "corrected_action", "residual", "gate", "operator_phase")
    rows = [{"t_s": f["t_s"][i], **{k: f[k][i] for k in keys}, "force": force[4 * i:4 * i + 4]}
            for i in range(len(f["t_s"]))]
    return rows, op


def test_a_nominal_press_draws_no_intervention():
    # Touch-down crosses the band's low edge for a few ticks: a transient, not a reason to take over.
    rows, op = _rollout(lambda env: PressThenLift(env, t_lift=99, t_lower=99), time_limit_s=4.0)
    assert max(r["force"].max() for r in rows) > 5.0          # it did press
    assert op.interventions == [] and all(r["gate"] == 0 for r in rows)
    assert all(np.array_equal(r["corrected_action"], r["base_action"]) for r in rows)


def test_operator_reacts_after_its_delay_and_not_before_then_lets_go():
    rows, op = _rollout(PressThenLift)
    assert len(op.interventions) >= 1
    iv = op.interventions[0]
    onset, react = iv["onset_t_s"], iv["reaction_t_s"]
    assert iv["kind"] == "lost" and 2.5 < onset < 2.9           # the lift at 2.5 s loses contact (the soft wrist lags)
    gate = np.array([r["gate"] for r in rows])
    t = np.array([r["t_s"] for r in rows])
    first = t[np.argmax(gate == 1)]
    # Nothing before the reaction delay (0.2-0.3 s) has passed; the take-over at the first command after it.
    assert np.all(gate[t < onset + 0.2 - 1e-9] == 0)
    assert first == pytest.approx(react) and onset + 0.2 - 1e-9 <= first <= onset + 0.3 + DT + 1e-9
    # It pushes the tool back onto the cucumber (force back inside the band) while the command is lifted ...
    held = [r for r in rows if 3.3 <= r["t_s"] < 4.5]
    assert all(r["gate"] == 1 for r in held)
    assert all(4.5 <= r["force"][-1] <= 11.5 for r in held)
    lift_m = PressThenLift(make_env("peel_cucumber", render=False)).lift_m
    assert np.mean([r["residual"][2] for r in held]) < -0.6 * lift_m  # about what the command was lifted
    # ... and lets go once the lowered command alone is nominal again: exactly the base command after.
    assert op.phase == IDLE and iv["end_t_s"] is not None and 4.5 < iv["end_t_s"] < 6.5
    after = [r for r in rows if r["t_s"] >= iv["end_t_s"] - 1e-9]
    assert after and all(r["gate"] == 0 and np.array_equal(r["corrected_action"], r["base_action"]) for r in after)


def test_corrections_are_ramped_and_bounded_per_step():
    cfg = OperatorConfig()
    k = make_env("peel_cucumber", render=False).press_stiffness_n_per_m
    rows, _ = _rollout(PressThenLift, config=cfg)
    res = np.array([r["residual"] for r in rows])
    steps = np.linalg.norm(np.diff(res[:, :3], axis=0), axis=1)
    assert steps.max() <= cfg.max_step_m(DT, k) + 1e-9   # at most ~6.8 mm per step
    assert np.linalg.norm(res[np.argmax([r["gate"] for r in rows]), :3]) <= cfg.max_rate_n_s / k * DT + 1e-9
    assert np.all(res[:, 3:] == 0.0)                            # rotations are never corrected


def test_gate_is_one_exactly_on_the_operators_commands():
    rows, op = _rollout(PressThenLift)
    for r in rows:
        engaged = r["operator_phase"] in (HOLDING, EASING)
        assert r["gate"] == int(engaged)
        if not engaged:
            assert np.array_equal(r["corrected_action"], r["base_action"]) and not r["residual"].any()
        assert np.array_equal(r["residual"], r["corrected_action"] - r["base_action"])
    t = np.array([r["t_s"] for r in rows])
    gate = np.array([r["gate"] for r in rows])
    for iv in op.interventions:                                 # each record spans its gate-1 run exactly
        inside = (t >= iv["reaction_t_s"] - 1e-9) & (t < (iv["end_t_s"] or np.inf) - 1e-9)
        assert np.all(gate[inside] == 1)


def test_operator_turns_most_scripted_noisy_failures_into_successes():
    # 5 seeds per task here (the benchmark counts 10 per task, README); the base alone is the
    # same policy, seed for seed, without the operator.
    seeds = range(500000, 500005)
    failures = converted = broken = 0
    counts = {}
    for task in ("erase_whiteboard", "peel_cucumber", "pivot_box", "wipe_vase"):
        env = make_env(task, render=False, time_limit_s=16.0)   # operator successes take <= 12 s
        c = [0, 0]
        for seed in seeds:
            with ControlLoop(SimRobot(env), load_policy("scripted:noisy", env)) as loop:
                base = loop.run(seed=seed).summary["status"]["success"]
            op = InterventionOperator(env, seed=operator_seed(seed))
            with ControlLoop(SimRobot(env), load_policy("scripted:noisy", env), hook=op) as loop:
                with_op = loop.run(seed=seed).summary["status"]["success"]
            failures += not base
            c[0] += not base
            converted += (not base) and with_op
            c[1] += (not base) and with_op
            broken += base and not with_op
        counts[task] = f"{c[1]}/{c[0]}"
    assert failures >= 10, counts                               # the noisy policy does fail
    assert converted > failures / 2 and broken <= 1, (counts, broken)


def test_operator_needs_the_task_hooks():
    class NoHooks:
        unwrapped = property(lambda self: self)
        dt_s = DT
        force_band_n = (1.0, 2.0)

    with pytest.raises(TypeError, match="nominal_force_n"):
        InterventionOperator(NoHooks())
    with pytest.raises(ValueError, match="delay_s"):
        OperatorConfig(delay_s=(0.3, 0.2)).validate()
    env = make_env("peel_cucumber", render=False)
    env.reset(seed=0)
    op = InterventionOperator(env)
    with pytest.raises(ValueError, match="finite"):
        op.correct(np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]))


def test_intervention_collection_records_the_streams_and_resumes(tmp_path):
    s = collect_interventions("peel_cucumber", 2, tmp_path, policy="scripted:noisy", progress=False)
    assert s["complete"] == 2 and not s["errors"] and s["with_interventions"] >= 1
    eps = list(EpisodeStore(tmp_path).iter_episodes(images=False))
    assert [e.meta["seed"] for e in eps] == [500000, 500001]
    for ep in eps:
        f, ch, m = ep.frames, ep.streams["chunks"], ep.meta
        T = len(f["t_s"])
        assert m["kind"] == "intervention" and m["policy"] == "scripted:noisy" and m["predicted_wrench"]
        for name in ("base_action", "corrected_action", "residual", "base_wrench"):
            assert f[name].shape == (T, 6), name
        assert f["gate"].shape == (T,) and set(np.unique(f["gate"])) <= {0, 1}
        np.testing.assert_array_equal(f["residual"], f["corrected_action"] - f["base_action"])
        off = f["gate"] == 0
        assert not f["residual"][off].any()                     # outside interventions: the base command
        np.testing.assert_array_equal(f["action"], np.clip(f["corrected_action"], *_workspace("peel_cucumber")))
        C = len(ch["t_s"])
        assert ch["actions"].shape == (C, 30, 6) and ch["wrenches"].shape == (C, 30, 6)
        np.testing.assert_array_equal(ch["start_frame"], 30 * np.arange(C))
        k = np.arange(T)
        np.testing.assert_array_equal(f["base_action"], ch["actions"][k // 30, k % 30])
        np.testing.assert_array_equal(f["chunk_step"], k % 30)
        assert m["intervention_frames"] == int(f["gate"].sum()) and m["operator"]["seed"] == operator_seed(m["seed"])
    again = collect_interventions("peel_cucumber", 2, tmp_path, policy="scripted:noisy", progress=False)
    assert again["collected"] == 0 and again["skipped"] == 2
    with pytest.raises(ValueError, match="collected with"):
        collect_interventions("peel_cucumber", 2, tmp_path, policy="scripted:privileged", progress=False)


def test_perturbed_intervention_episodes_follow_the_nominal_ones(tmp_path):
    s = collect_interventions("peel_cucumber", 1, tmp_path, policy="scripted:noisy", progress=False,
                              perturbed_episodes=1)
    assert s["complete"] == 2 and not s["errors"]
    eps = list(EpisodeStore(tmp_path).iter_episodes(images=False))
    assert [(e.meta["seed"], e.meta["sim_config"]["perturbation"]) for e in eps] == [(500000, False), (500001, True)]
    assert eps[1].meta["perturbation"]["t_s"] > 0           # the perturbation it ran under is recorded
    with pytest.raises(ValueError, match="collected with"):  # the same store asked for all-nominal episodes
        collect_interventions("peel_cucumber", 2, tmp_path, policy="scripted:noisy", progress=False)
    with pytest.raises(ValueError, match=">= 0"):
        collect_interventions("peel_cucumber", 1, tmp_path, policy="scripted:noisy", progress=False,
                              perturbed_episodes=-1)


def _workspace(task):
    env = make_env(task, render=False)
    return env.workspace_lo, env.workspace_hi


def test_a_policy_spec_names_a_scripted_mode_or_an_existing_checkpoint(tmp_path):
    env = make_env("peel_cucumber", render=False)
    assert load_policy("scripted:noisy", env).spec == load_policy("scripted", env).spec == "scripted:noisy"
    with pytest.raises(ValueError, match="unknown scripted mode"):
        load_policy("scripted:bogus", env)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(str(tmp_path / "missing"), env)
