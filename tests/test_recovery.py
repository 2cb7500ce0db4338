"""The recovering operator and what it rests on: an expert resumed mid-episode carries on from
the state it finds (no jump, task finished), its gains are per second, the operator takes over a
failing 1 Hz chunk policy and recovers the episode, labels exactly its own commands, hands back
without a jump or holds to the end where the task needs it; a corrector of a base without a force
encoder trains its own."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fawam.collect.interventions import collect_interventions, run_intervention_episode
from fawam.data.store import load_episode
from fawam.models.force import ForceEncoder, ForceEncoderConfig
from fawam.models.residual import ResidualConfig, ResidualCorrector
from fawam.policies.load import load_policy
from fawam.runtime import RuntimeConfig
from fawam.sim import make_env, make_expert
from fawam.sim.experts import nearest_on_path, per_step
from fawam.sim.operator import EASING, InterventionOperator, operator_seed
from fawam.sim.recovery import RecoveryConfig, RecoveryOperator, make_operator
from fawam.suite import TASK_NAMES
from fawam.presets import ResidualTrainConfig
from fawam.train.residual import OWN, episode_samples, load_force_encoder, train_residual

SMALL_FORCE = ForceEncoderConfig(hidden_dim=32, out_dim=16)


def _expert_episode(task, seed, resume_at_s=None):
    """The privileged expert at 30 Hz through env.step, replaced at `resume_at_s` by a new one
    resumed from the state then. Returns (info at the end, |first resumed command - held target|)."""
    env = make_env(task, render=False)
    e = env.unwrapped
    obs, info = env.reset(seed=seed)
    expert = make_expert(task, env, mode="privileged")
    expert.reset(obs, info)
    jump = None
    while True:
        if jump is None and resume_at_s is not None and e.t_s >= resume_at_s - 1e-9:
            expert = make_expert(task, env, mode="privileged")
            expert.resume(e.state_observation())
            a = expert.act(obs)
            jump = float(np.linalg.norm(a[:3] - e.held_target()[:3]))
        else:
            a = expert.act(obs)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            return info, jump


@pytest.mark.parametrize("task", TASK_NAMES)
def test_an_expert_resumed_mid_task_finishes_it_from_where_the_tool_is(task):
    info, jump = _expert_episode(task, seed=500_001, resume_at_s=4.0)
    assert info["success"], info["failure_reason"]
    # Its first command continues from the target the controller held: a step's worth of motion
    # (the approach's 12 cm/s at most), not a jump to where a fresh plan would start.
    assert jump < 0.2 * (1 / 30) + 0.004


def test_gains_are_per_second_so_the_expert_runs_at_any_rate():
    assert per_step(0.3, 1 / 30) == 0.3                        # at 30 Hz exactly the tuned fraction
    four = 1 - (1 - per_step(0.3, 1 / 120)) ** 4               # four 120 Hz steps remove what one 30 Hz step does
    assert four == pytest.approx(0.3, abs=1e-12)
    assert per_step(0.3, 1 / 10) == pytest.approx(1 - 0.7**3)


def test_the_nearest_point_of_a_repeated_path_follows_the_tools_heading():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])   # the same lane three times
    assert nearest_on_path(path, np.array([0.3, 0.01])) == (0, pytest.approx(0.3))
    seg, s = nearest_on_path(path, np.array([0.3, 0.01]), heading=np.array([-1.0, 0.0]))
    assert seg == 1 and s == pytest.approx(0.7)                # moving back: the return stroke


def _pivot_intervention(seed, operator_cls=RecoveryOperator, perturbation=False):
    env = make_env("pivot_box", render=False, perturbation=perturbation)
    op = operator_cls(env, seed=operator_seed(seed))
    ep, roll = run_intervention_episode(env, load_policy("scripted:privileged", env), seed, op,
                                        config=RuntimeConfig())
    return ep, op, roll.summary["status"]


def test_the_operator_recovers_a_jamming_chunk_policy_on_pivot_and_holds_to_the_end():
    seed = 500_003
    _, _, base = _pivot_intervention(seed, operator_cls=lambda env, seed: None)
    assert not base["success"]                                 # the 1 Hz chunk of the 30 Hz expert jams
    ep, op, status = _pivot_intervention(seed)
    assert status["success"], status["failure_reason"]
    f = ep["streams"]["frames"]
    gate = f["gate"].astype(bool)
    first = int(np.argmax(gate))
    assert gate[first:].all()                                  # Pivot is held to the end once taken over
    iv = op.interventions[0]
    assert 0.2 - 1e-9 <= iv["delay_s"] <= 0.3 + 1 / 30 + 1e-9  # after a human reaction time
    np.testing.assert_array_equal(f["residual"][~gate], 0.0)   # its own commands only carry a label
    np.testing.assert_array_equal(f["residual"], f["corrected_action"] - f["base_action"])


def test_a_handed_back_command_fades_into_the_base_without_a_jump():
    env = make_env("erase_whiteboard", render=False)
    seed = 500_002                                             # the operator takes over and hands back
    op = RecoveryOperator(env, seed=operator_seed(seed))
    ep, roll = run_intervention_episode(env, load_policy("scripted:privileged", env), seed, op,
                                        config=RuntimeConfig())
    assert roll.summary["status"]["success"]
    f = ep["streams"]["frames"]
    phase, res = f["operator_phase"], f["residual"][:, :3]
    easing = np.flatnonzero(phase == EASING)
    assert len(easing) > 0 and any(iv["end_t_s"] is not None for iv in op.interventions)   # it let go
    steps = RecoveryConfig().handback_s * 30
    for k in easing:
        # While handing back the residual shrinks by its 1/15 each step (the expert still moving).
        assert np.linalg.norm(res[k]) <= np.linalg.norm(res[k - 1]) * (1 - 1 / steps) + 0.002
    after = easing[-1] + 1
    if after < len(phase):
        assert f["gate"][after] == 0 and not res[after].any()


def test_operators_by_name_and_config_errors():
    env = make_env("peel_cucumber", render=False)
    assert type(make_operator("press", env)) is InterventionOperator
    assert type(make_operator("recovery", env)) is RecoveryOperator
    with pytest.raises(ValueError, match="unknown operator 'teleop'"):
        make_operator("teleop", env)
    with pytest.raises(ValueError, match="handback_s"):
        RecoveryConfig(handback_s=0.0).validate()
    assert RecoveryConfig().to_dict()["operator"] == "recovery"


def test_a_corrector_without_a_stage2_encoder_trains_its_own():
    enc, stats, info = load_force_encoder(OWN, SMALL_FORCE)
    assert stats is None and info["source"] == OWN and all(p.requires_grad for p in enc.parameters())
    c = ResidualConfig(force=SMALL_FORCE, train_encoder=True)
    m = ResidualCorrector(c, enc)
    m.train()
    assert m.force_encoder.training
    before = {k: v.clone() for k, v in m.force_encoder.state_dict().items()}
    opt = torch.optim.AdamW(m.trainable_parameters(), lr=1e-2)
    torch.manual_seed(0)
    x = {"proprio": torch.randn(8, 12), "base_delta": torch.randn(8, 10, 6), "wrench_window": torch.randn(8, 60, 6),
         "pred_wrench": torch.randn(8, 10, 6), "wrench_error": torch.randn(8, 10, 6)}
    res, logit = m(**x)
    (res.pow(2).mean() + (logit - 1).pow(2).mean()).backward()
    opt.step()
    assert any(not torch.equal(before[k], v) for k, v in m.force_encoder.state_dict().items())
    frozen = ResidualCorrector(ResidualConfig(force=SMALL_FORCE), ForceEncoder(SMALL_FORCE))
    assert not any(p.requires_grad for p in frozen.force_encoder.parameters())


def test_a_later_round_runs_the_corrector_in_the_loop_and_labels_only_what_the_operator_did(tmp_path):
    r1 = tmp_path / "r1"
    assert collect_interventions("wipe_vase", 3, r1, policy="scripted:noisy", progress=False)["complete"] == 3
    mc = ResidualConfig(force=SMALL_FORCE)
    # A target past the end of the chunk a frame runs in is masked: the runtime never applies it.
    path = next((r1 / "wipe_vase").glob("episode_*"))
    s1, steps = episode_samples(path, mc), load_episode(path, images=False).frames["chunk_step"]
    left = 30 - np.asarray(steps[:len(s1)], int)
    assert all(s1.mask[k, :left[k]].all() and not s1.mask[k, left[k]:].any()
               for k in range(len(s1) - mc.residual_steps))
    tc = ResidualTrainConfig(epochs=6, ckpt_every_epochs=3, eval_every_epochs=3, per_class=32)
    train_residual(r1, tmp_path / "run", mc, tc, force_encoder=OWN, progress=False)
    r2 = tmp_path / "r2"
    s = collect_interventions("wipe_vase", 3, r2, policy="scripted:noisy", progress=False, first_seed=500_010,
                              corrector=str(tmp_path / "run" / "final"), operator="press")   # it lets go sooner
    assert s["complete"] == 3
    dropped = 0
    for path in sorted((r2 / "wipe_vase").glob("episode_*")):
        ep = load_episode(path, images=False)
        active, gate = ep.frames["corrector_active"].astype(bool), ep.frames["gate"].astype(bool)
        assert ep.meta["corrector"] == str(tmp_path / "run" / "final")
        # Where the corrector acted and the operator let it, the frame is no sample.
        assert len(episode_samples(path, mc)) == len(gate) - int((active & ~gate).sum())
        dropped += int((active & ~gate).sum())
    assert dropped > 0
    with pytest.raises(ValueError, match="collected with"):       # not mixed with a round without it
        collect_interventions("wipe_vase", 1, r2, policy="scripted:noisy", progress=False, first_seed=500_010,
                              operator="press")


def test_a_base_that_stalls_or_drifts_away_after_contact_is_abnormal():
    """Pivot bases that fail with no force-band trigger (docs/results/reproduce_compact_v1): one that
    touched the box top and hangs back in front of the end face (stalled), one pressing on the box
    top and drifting over it (lost: far past the end face)."""
    env = make_env("pivot_box", render=False)
    e = env.unwrapped
    env.reset(seed=500_001)
    op = RecoveryOperator(env, seed=operator_seed(500_001))
    op.reset()
    cfg = op.cfg
    gap = {"m": 0.03}
    e.contact_gap = lambda: (gap["m"], np.array([1.0, 0.0, 0.0]))
    assert e.nominal_force_n > 0 and op.abnormal(0.0) is None           # no contact made yet: the approach
    op.observe({"contact_force_n": np.array([1.5, 0.0]), "wrench_t_s": np.array([e.t_s + 0.01, e.t_s + 0.02])})
    assert op._last_touch_t == pytest.approx(e.t_s + 0.01)               # the last tick in contact
    assert op.abnormal(0.0) is None                                      # just left the box top
    op._last_touch_t = e.t_s - cfg.stall_s - 0.05
    assert op.abnormal(0.0) == "stalled"
    e.tool_velocity = lambda: np.array([-0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert op.abnormal(0.0) is None                                      # closing in on the face: on its way
    del e.tool_velocity
    assert op.abnormal(5.0) != "stalled"                                # in contact again
    op._last_touch_t, gap["m"] = e.t_s, -cfg.away_m - 0.01
    assert op.abnormal(0.0) == "lost"                                   # far past the end face
    # Over the box, 2.5 cm past the end face's plane and not touching: lost too. The task wants a
    # push from the reset on (its nominal force), though its band wants none off the face; the
    # demonstrator never goes there (it touches the table), and a perturbed FAWAM episode that
    # passed over the box without a touch timed out unnoticed before (docs/results/pivot_anatomy).
    op._last_touch_t, gap["m"] = None, -0.025
    assert e.force_band_n[0] == 0.0 and op.abnormal(0.0) == "lost"
