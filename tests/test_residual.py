"""The residual corrector (stage 3): its shapes and input sets, the frozen force encoder, balanced
batches, training on collected intervention data, checkpoints, runtime parity and bad inputs."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from fawam.collect.interventions import collect_interventions, run_intervention_episode
from fawam.data.normalize import Normalizer, Stats
from fawam.data.store import write_episode
from fawam.models import ActionDiT
from fawam.models.force import ForceEncoder, ForceEncoderConfig
from fawam.models.residual import ResidualConfig, ResidualCorrector
from fawam.presets import ResidualTrainConfig, model_preset
from fawam.policies.checkpoint import save_pretrained, weights_id
from fawam.policies.load import load_policy
from fawam.policies.residual_corrector import LearnedCorrector, corrector_features, pad_rows
from fawam.runtime import ControlLoop, CorrectorInputs, RuntimeConfig
from fawam.sim import make_env
from fawam.sim.operator import InterventionOperator, operator_seed
from fawam.sim.robot_io import SimRobot
from fawam.train.data import BalancedBatches
from fawam.train.residual import episode_samples, load_force_encoder, train_residual

SMALL_FORCE = ForceEncoderConfig(hidden_dim=32, out_dim=16)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # Batch-128 MLP steps: one thread is fastest, and on a shared 2-core machine far steadier.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _inputs(c: ResidualConfig, B: int = 3, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    out = {"proprio": r(B, 12), "base_delta": r(B, c.preview_steps, 6), "wrench_window": r(B, 60, 6)}
    if c.uses_prediction:
        out.update(pred_wrench=r(B, c.preview_steps, 6), wrench_error=r(B, c.error_steps, 6))
    return out


def _unit_normalizer(c: ResidualConfig) -> Normalizer:
    ones = lambda d: Stats(np.zeros(d), np.ones(d), -np.ones(d), np.ones(d), 1)  # noqa: E731
    return Normalizer({"wrench": ones(6), "wrench_error": ones(6), "base_delta": ones(6), "proprio": ones(12),
                       "residual": ones(6)})


# ---- the network -------------------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["full", "res_only"])
def test_corrector_outputs_a_residual_chunk_and_a_gate_logit(variant):
    c = ResidualConfig(variant=variant, error_steps=7, preview_steps=5, residual_steps=4)
    m = ResidualCorrector(c).eval()
    res, logit = m(**_inputs(c, B=3))
    assert res.shape == (3, 4, 6) and logit.shape == (3,)
    # Two shared hidden layers of 256 (GELU, dropout 0.1) under the two heads.
    linears = [l for l in m.trunk if isinstance(l, torch.nn.Linear)]
    assert [l.out_features for l in linears] == [256, 256] and linears[0].in_features == c.input_dim
    assert sum(isinstance(l, torch.nn.GELU) for l in m.trunk) == 2
    assert [l.p for l in m.trunk if isinstance(l, torch.nn.Dropout)] == [0.1, 0.1]


def test_residual_only_reads_ct_base_actions_and_proprio_only():
    full, ro = ResidualConfig(variant="full"), ResidualConfig(variant="res_only")
    d_c, H_p, H_e = full.force.out_dim, full.preview_steps, full.error_steps
    assert ro.input_dim == d_c + H_p * 6 + 12
    assert full.input_dim == ro.input_dim + H_e * 6 + H_p * 6
    m = ResidualCorrector(ro).eval()
    x = _inputs(ro)
    with pytest.raises(ValueError, match="residual-only"):
        m(**x, pred_wrench=torch.zeros(3, H_p, 6), wrench_error=torch.zeros(3, H_e, 6))
    # The full corrector does read the tracking error and the predicted wrench.
    mf = ResidualCorrector(full).eval()
    torch.nn.init.normal_(mf.residual_head.weight)
    x = _inputs(full)
    a = mf(**x)[0]
    assert not torch.equal(a, mf(**{**x, "wrench_error": x["wrench_error"] + 1})[0])
    assert not torch.equal(a, mf(**{**x, "pred_wrench": x["pred_wrench"] + 1})[0])
    with pytest.raises(ValueError, match="pred_wrench and wrench_error"):
        mf(x["proprio"], x["base_delta"], wrench_window=x["wrench_window"])


def test_the_force_encoder_is_frozen_and_gets_no_gradient():
    enc = ForceEncoder(ForceEncoderConfig())
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    c = ResidualConfig()
    m = ResidualCorrector(c, enc)
    m.train()
    assert not m.force_encoder.training and m.trunk.training          # frozen: eval whatever the trainer asks
    opt = torch.optim.AdamW(m.trainable_parameters(), lr=1e-2)
    for _ in range(3):
        res, logit = m(**_inputs(c))
        (res.pow(2).mean() + logit.pow(2).mean()).backward()
        assert all(p.grad is None for p in m.force_encoder.parameters())
        opt.step()
        opt.zero_grad()
    assert all(torch.equal(before[k], v) for k, v in m.force_encoder.state_dict().items())
    assert not any(p is q for p in m.trainable_parameters() for q in enc.parameters())


def test_force_encoder_loads_by_key_prefix_from_a_stage2_checkpoint(tmp_path):
    preset = model_preset("tiny")
    action = ActionDiT(preset.action)
    wrench = Stats(np.arange(6.0), np.full(6, 2.0), np.zeros(6), np.ones(6), 10)
    save_pretrained(tmp_path / "action", {"stage": "action", "model": preset.to_dict()}, {"action": action},
                    Normalizer({"wrench": wrench}))
    enc, stats, info = load_force_encoder(tmp_path / "action", ForceEncoderConfig())
    assert enc.config == preset.action.force and info["weights"] == weights_id(action.force_encoder.state_dict())
    assert all(torch.equal(v, action.force_encoder.state_dict()[k]) for k, v in enc.state_dict().items())
    np.testing.assert_array_equal(stats.mean, wrench.mean)               # its input normalisation comes along
    assert not any(p.requires_grad for p in enc.parameters())
    fresh, none, info = load_force_encoder("fresh", SMALL_FORCE)
    assert none is None and info["source"] == "fresh" and fresh.config == SMALL_FORCE


def test_balanced_batches_hold_64_interventions_and_64_others():
    gate = np.zeros(1000)
    gate[np.random.default_rng(0).choice(1000, 90, replace=False)] = 1
    b = BalancedBatches(gate, per_class=64, seed=3)
    seen = []
    for step in range(4):
        pos, neg = b.batch(step)
        assert len(pos) == len(neg) == 64
        assert np.all(gate[pos] == 1) and np.all(gate[neg] == 0)
        seen.append(pos)
    # 90 intervention samples: the first 90 drawn are each of them once (a permutation), then a new cycle.
    first = np.concatenate(seen)[:90]
    assert len(np.unique(first)) == 90
    again = BalancedBatches(gate, per_class=64, seed=3)
    assert all(np.array_equal(x, y) for x, y in zip(b.batch(7), again.batch(7)))   # a function of (seed, step)
    assert b.steps_per_epoch() == 8
    with pytest.raises(ValueError, match="both classes"):
        BalancedBatches(np.zeros(10))


# ---- data, training, checkpoints ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def intervention_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("interventions")
    s = collect_interventions("wipe_vase", 3, root, policy="scripted:noisy", progress=False)
    assert s["complete"] == 3 and s["intervention_frames"] > 0
    return root


class _Spy(LearnedCorrector):
    """The runtime corrector with its network replaced by a recorder of the features it is given
    (it never corrects)."""

    def predict(self, features):
        self.seen.append({k: v.copy() for k, v in features.items()})
        return np.zeros((self.config.residual_steps, 6)), 0.0


FEATURES = ("wrench_window", "proprio", "base_actions", "pred_wrench", "wrench_error")


def test_training_collection_and_runtime_build_bit_identical_features(tmp_path):
    # One intervention episode collected through the runtime (operator in the loop), with the
    # corrector called at every 30 Hz step boundary: training rebuilds from the stored episode
    # exactly the features the runtime built online, every bit of every frame.
    cfg = ResidualConfig()
    env = make_env("wipe_vase", render=False, time_limit_s=8.0)
    spy = _Spy(ResidualCorrector(cfg), _unit_normalizer(cfg))
    spy.seen = []
    op = InterventionOperator(env, seed=operator_seed(6))
    episode, rollout = run_intervention_episode(env, load_policy("scripted:noisy", env), 6, op, corrector=spy,
                                                config=RuntimeConfig(corrector_hz=30.0),
                                                recorder_kw={"meta": {"task": "wipe_vase"}})
    s = episode_samples(write_episode(tmp_path, episode), cfg)
    assert episode["meta"]["intervention_frames"] > 0 and rollout.summary["corrector"]["skipped"] == 0
    assert len(s) == len(spy.seen) > 100
    for name in FEATURES:
        online = np.stack([x[name] for x in spy.seen])
        assert getattr(s, name).dtype == online.dtype == np.float64, name
        np.testing.assert_array_equal(getattr(s, name), online, err_msg=name)
    assert np.abs(s.wrench_error).max() > 0.5                           # a real tracking error, not zeros


def test_a_gate_at_or_below_tau_leaves_the_base_commands_untouched():
    class AlwaysOn(LearnedCorrector):
        def predict(self, features):
            return np.full((self.config.residual_steps, 6), 0.01), 0.7

    env = make_env("peel_cucumber", render=False, time_limit_s=3.0)
    c = ResidualConfig()
    cmds = {}
    for key, corr, tau in (("base", None, 0.8), ("tau", AlwaysOn(ResidualCorrector(c), _unit_normalizer(c)), 0.7),
                           ("on", AlwaysOn(ResidualCorrector(c), _unit_normalizer(c)), 0.5)):
        with ControlLoop(SimRobot(env), load_policy("scripted:noisy", env), corr,
                         RuntimeConfig(tau=tau, record_trace=True)) as loop:
            cmds[key] = loop.run(seed=1).trace["command"]
    np.testing.assert_array_equal(cmds["tau"], cmds["base"])              # g = 0.7 <= tau = 0.7: bit for bit
    assert not np.array_equal(cmds["on"][:20], cmds["base"][:20])


def test_a_tiny_training_run_reduces_the_loss_and_round_trips_exactly(intervention_store, tmp_path):
    mc = ResidualConfig(force=SMALL_FORCE)
    tc = ResidualTrainConfig(epochs=8, ckpt_every_epochs=4, eval_every_epochs=4, per_class=32)
    out = train_residual(intervention_store, tmp_path / "run", mc, tc, force_encoder="fresh", progress=False)
    rows = list(csv.DictReader(open(tmp_path / "run" / "metrics.csv")))
    assert len(rows) == 8 and float(rows[-1]["loss"]) < 0.6 * float(rows[0]["loss"])
    cfg = json.loads((tmp_path / "run" / "final" / "config.json").read_text())
    assert cfg["stage"] == "residual" and cfg["train"]["per_class"] == 32 and cfg["force_encoder"]["source"] == "fresh"
    assert out["train_intervention_samples"] > 0
    # The checkpoint rebuilds the same corrector: same weights, same statistics, same outputs bit for bit.
    corr = LearnedCorrector.from_pretrained(tmp_path / "run" / "final")
    assert (tmp_path / "run" / "final" / "normalizer.json").is_file()
    s = episode_samples(next((intervention_store / "wipe_vase").glob("episode_*")), mc)
    k = int(np.argmax(s.gate > 0))
    x = {name: getattr(s, name)[k] for name in FEATURES}
    r1, g1 = corr.predict(x)
    again = LearnedCorrector.from_pretrained(tmp_path / "run" / "final")
    r2, g2 = again.predict(x)
    assert r1.shape == (10, 6) and 0.0 <= g1 <= 1.0
    np.testing.assert_array_equal(r1, r2)
    assert g1 == g2
    assert weights_id(corr.model.state_dict()) == weights_id(again.model.state_dict())
    assert cfg["modules"]["corrector"] == weights_id(corr.model.state_dict())


def test_training_resumes_where_it_stopped(intervention_store, tmp_path):
    mc = ResidualConfig(force=SMALL_FORCE, variant="res_only")
    straight = train_residual(intervention_store, tmp_path / "a", mc,
                              ResidualTrainConfig(epochs=4, ckpt_every_epochs=2, per_class=16, max_steps_per_epoch=3),
                              force_encoder="fresh", progress=False)
    train_residual(intervention_store, tmp_path / "b", mc,
                   ResidualTrainConfig(epochs=2, ckpt_every_epochs=2, per_class=16, max_steps_per_epoch=3),
                   force_encoder="fresh", progress=False)
    resumed = train_residual(intervention_store, tmp_path / "b", mc,
                             ResidualTrainConfig(epochs=4, ckpt_every_epochs=2, per_class=16, max_steps_per_epoch=3),
                             force_encoder="fresh", progress=False)
    assert resumed["steps"] == straight["steps"] == 12
    a = LearnedCorrector.from_pretrained(tmp_path / "a" / "final").model.state_dict()
    b = LearnedCorrector.from_pretrained(tmp_path / "b" / "final").model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)                       # the uninterrupted run, exactly
    assert len(list(csv.DictReader(open(tmp_path / "b" / "metrics.csv")))) == 4


def test_a_store_with_nothing_held_out_warns_and_the_run_records_it(intervention_store):
    from fawam.train.residual import residual_stage
    from fawam.train.stages import NoHeldOutWarning

    # The fixture's three seeds (500000-500002) hold none with seed % 10 == 9.
    with pytest.warns(NoHeldOutWarning, match="fawam collect --interventions") as record:
        stage = residual_stage(intervention_store, ResidualConfig(force=SMALL_FORCE), force_encoder="fresh")
    assert len(record) == 1 and stage.val_data is None
    assert stage.info["heldout_episodes"] == stage.config["data"]["heldout_episodes"] == 0


def _train_cli(store, out, name, epochs):
    """`fawam train --stage residual ...` in a fresh process."""
    return [sys.executable, "-c", "import sys; from fawam.cli import main; sys.exit(main())", "train", "--stage",
            "residual", "--preset", "tiny", "--intervention-data", str(store), "--force-encoder", "fresh",
            "--out", str(out), "--run-name", name, "--epochs", str(epochs), "--per-class", "16",
            "--max-steps-per-epoch", "3", "--ckpt-every-epochs", "2", "--threads", "1", "--no-progress"]


def test_a_killed_run_resumes_from_its_saved_step_on_the_uninterrupted_curve(intervention_store, tmp_path):
    # The run to kill is configured far longer than it will live; epochs may change on resume.
    proc = subprocess.Popen(_train_cli(intervention_store, tmp_path, "killed", 100_000), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    latest = tmp_path / "killed" / "checkpoints" / "latest"
    t0 = time.time()
    while not latest.exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.time() - t0 < 120, "no checkpoint within 2 minutes"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved_step = json.loads((latest.parent / latest.read_text().strip() / "training_state" /
                             "trainer_state.json").read_text())["step"]
    assert saved_step % 6 == 0 and not (tmp_path / "killed" / "final").exists()    # every 2 epochs of 3 steps
    epochs = saved_step // 3 + 3
    procs = {name: subprocess.Popen(_train_cli(intervention_store, tmp_path, name, epochs), stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True) for name in ("killed", "straight")}
    out = {}
    for name, p in procs.items():
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr[-3000:]
        out[name] = json.loads(stdout)
    assert out["killed"]["resumed_from"] == saved_step and out["straight"]["epochs"] == epochs
    a, b = (list(csv.DictReader(open(tmp_path / n / "metrics.csv"))) for n in ("killed", "straight"))
    assert [int(r["step"]) for r in a] == [int(r["step"]) for r in b] == list(range(3, 3 * epochs + 1, 3))
    for key in ("loss", "mse", "bce"):
        np.testing.assert_allclose([float(r[key]) for r in a], [float(r[key]) for r in b], rtol=1e-6, err_msg=key)
    wa, wb = (LearnedCorrector.from_pretrained(tmp_path / n / "final").model.state_dict() for n in ("killed", "straight"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


# ---- inputs at runtime ------------------------------------------------------------------------------

def test_corrector_rejects_bad_inputs_with_clear_errors():
    c = ResidualConfig(force=SMALL_FORCE)
    corr = LearnedCorrector(ResidualCorrector(c), _unit_normalizer(c))
    ok = dict(wrench_window=np.zeros((60, 6)), proprio=np.zeros(12), base_actions=np.zeros((10, 6)),
              pred_wrench=np.zeros((10, 6)), wrench_error=np.zeros((10, 6)))
    r, g = corr.predict(ok)
    assert r.shape == (10, 6) and np.all(r == 0) and g == pytest.approx(0.5)   # starts from "change nothing"
    for key, bad, msg in (("wrench_window", np.full((60, 6), np.nan), "wrench_window contains NaN"),
                          ("proprio", np.zeros(11), r"proprio has shape \(11,\)"),
                          ("base_actions", np.zeros((9, 6)), "base_actions has shape"),
                          ("wrench_error", np.array([[np.inf] * 6] * 10), "wrench_error contains NaN or inf")):
        with pytest.raises(ValueError, match=msg):
            corr.predict({**ok, key: bad})
    with pytest.raises(ValueError, match="needs pred_wrench"):
        corr.predict({**ok, "pred_wrench": None})
    with pytest.raises(ValueError, match="base_actions contains NaN"):      # a non-finite chunk, through step
        corr.step(CorrectorInputs(np.zeros((60, 6)), np.zeros((60, 6)), np.full((30, 6), np.nan), np.zeros((30, 6)), 0,
                                  np.zeros(12)))
    with pytest.raises(ValueError, match="expected \\[B, 60, 6\\]"):
        ResidualCorrector(c)(torch.zeros(1, 12), torch.zeros(1, 10, 6), wrench_window=torch.zeros(1, 30, 6),
                             pred_wrench=torch.zeros(1, 10, 6), wrench_error=torch.zeros(1, 10, 6))


@pytest.mark.parametrize("variant", ["full", "res_only"])
def test_the_numpy_runtime_path_computes_what_the_torch_module_does(variant):
    c = ResidualConfig(variant=variant)
    torch.manual_seed(1)
    model = ResidualCorrector(c)
    torch.nn.init.normal_(model.residual_head.weight, std=0.05)       # a non-trivial residual head
    fast = LearnedCorrector(model, _unit_normalizer(c))
    ref = LearnedCorrector(model, _unit_normalizer(c), backend="torch")
    rng = np.random.default_rng(0)
    kw = dict(wrench_window=rng.normal(0, 3, (60, 6)), proprio=rng.normal(size=12), base_actions=rng.normal(size=(10, 6)))
    if c.uses_prediction:
        kw.update(pred_wrench=rng.normal(size=(10, 6)), wrench_error=rng.normal(size=(10, 6)))
    (r1, g1), (r2, g2) = fast.predict(kw), ref.predict(kw)
    assert np.abs(r2).max() > 0.1
    np.testing.assert_allclose(r1, r2, atol=1e-5)
    assert g1 == pytest.approx(g2, abs=1e-6)


def test_features_pad_past_the_chunk_end_and_track_the_error_at_step_ends():
    c = ResidualConfig(error_steps=3, preview_steps=4)
    acts, wr = np.arange(30.0)[:, None] * np.ones(6), np.ones((30, 6))
    window = np.tile(np.arange(60.0)[:, None], (1, 6))                 # sample i reads i
    x = corrector_features(c, CorrectorInputs(window, np.full((60, 6), 2.0), acts, wr, 28, np.zeros(12)))  # step 28
    np.testing.assert_array_equal(x["base_actions"][:, 0], [28, 29, 29, 29])
    np.testing.assert_array_equal(x["pred_wrench"], np.ones((4, 6)))
    np.testing.assert_array_equal(x["wrench_error"][:, 0], [51 - 2, 55 - 2, 59 - 2])   # the last sample of each step
    same = corrector_features(c, CorrectorInputs(window, window, acts, wr, 0, np.zeros(12)))
    assert not same["wrench_error"].any()                              # prediction = measurement: zero error
    np.testing.assert_array_equal(pad_rows(acts, 0, 2), acts[:2])
    ro = corrector_features(ResidualConfig(variant="res_only"),
                            CorrectorInputs(window, None, acts, None, 3, np.zeros(12)))
    assert set(ro) == {"wrench_window", "proprio", "base_actions"}
