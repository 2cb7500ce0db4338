"""The VLA baselines (src/fawam/models/vla.py, train/vla.py, policies/vla_policy.py) and GE-Act:
each variant learns, the MoE routes top-1 with Switch's balance loss, the force paths are silent
at init, `fawam train --stage vla` writes a checkpoint the runtime runs, a vision-only VLA
ignores the wrench. Tiny preset, a few steps each.
"""

import math

import numpy as np
import pytest
import torch

from fawam import cli
from fawam.models.vla import TopOneMoE, Vla, load_balancing_loss
from fawam.policies.checkpoint import read_config
from fawam.policies.fawam_policy import FawamPolicy
from fawam.policies.load import load_policy
from fawam.policies.vla_policy import VlaPolicy
from fawam.presets import WINDOW_PRESETS, vla_preset
from fawam.train.stages import RunOptions, build_stage
from fawam.train.trainer import run_stage
from synthetic_store import write_synthetic_store

TASKS = ("erase_whiteboard", "wipe_vase")
VARIANTS = ("none", "forcevla", "tavla")
FAST = {"steps": 6, "ckpt_every": 3, "log_every": 1, "eval_every": 0}


def tiny_vla(force, seed=0):
    torch.manual_seed(seed)
    return Vla(vla_preset("tiny", force, WINDOW_PRESETS["tiny"]).vla)


def batch(c, B=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return {"latents": r(B, c.num_views, c.latent_channels, *c.latent_hw), "task_id": torch.arange(B) % c.num_tasks,
            "instr_tokens": torch.randint(1, c.vocab_size, (B, c.instruction_len), generator=g),
            "proprio": r(B, c.proprio_dim), "wrench_window": r(B, c.wrench_window, 6),
            "actions": r(B, c.chunk_len, 6), "future_wrench": r(B, c.chunk_len, 6)}


#################################################################################
#                                 The model                                     #
#################################################################################

@pytest.mark.parametrize("force", VARIANTS)
def test_each_variant_overfits_one_batch(force):
    torch.set_num_threads(1)
    m = tiny_vla(force)
    b = batch(m.config)
    alpha, noise = torch.full((4,), 0.5), torch.randn(4, m.config.chunk_len, m.config.z_dim,
                                                      generator=torch.Generator().manual_seed(1))
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    losses = []
    for _ in range(80):
        out = m.loss(**b, alpha=alpha, noise=noise)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    assert losses[-1] < 0.1 * losses[0], losses[::10]
    assert set(out) == {"loss", "action"} | {"none": set(), "forcevla": {"balance"}, "tavla": {"force"}}[force]


def test_top_one_routing_sends_each_token_to_its_best_expert_scaled_by_its_probability():
    torch.manual_seed(0)
    moe = TopOneMoE(16, 32, num_experts=4)
    x = torch.randn(2, 9, 16)
    out, _ = moe(x)
    probs = moe.router(x).softmax(-1)
    for b in range(2):
        for n in range(9):
            e = int(probs[b, n].argmax())
            np.testing.assert_allclose(out[b, n].detach(), (probs[b, n, e] * moe.experts[e](x[b, n])).detach(),
                                       atol=1e-6)
    with torch.no_grad():
        moe.router.bias.copy_(torch.tensor([0.0, 0.0, 100.0, 0.0]))       # expert 2 takes every token
    out, balance = moe(x)
    (out.sum() + balance).backward()
    grads = [e.fc1.weight.grad for e in moe.experts]
    assert all(g is not None for g in grads)                            # DDP needs a gradient for every expert
    assert [bool(g.abs().sum() > 0) for g in grads] == [False, False, True, False]


def test_the_load_balancing_loss_is_smallest_for_balanced_routing():
    E = 4

    def confident(routes):                                               # near one-hot router outputs
        idx = torch.tensor(routes)
        return torch.nn.functional.one_hot(idx, E).float() * 0.96 + 0.01, idx   # rows sum to 1
    balanced = load_balancing_loss(*confident([0, 1, 2, 3] * 4), E)
    skewed = load_balancing_loss(*confident([0, 0, 0, 1, 1, 2, 3, 3]), E)
    collapsed = load_balancing_loss(*confident([2] * 16), E)
    assert float(balanced) == pytest.approx(1.0)
    assert 1.0 < float(skewed) < float(collapsed)
    assert float(collapsed) == pytest.approx(E * 0.97, rel=1e-6)         # every token on one expert: ~E
    # The gradient moves router probability away from the overloaded expert.
    logits = torch.zeros(8, E, requires_grad=True)
    load_balancing_loss(logits.softmax(-1), torch.tensor([0, 0, 0, 0, 0, 1, 2, 3]), E).backward()
    assert (logits.grad[:, 0] > 0).all() and (logits.grad[:, 1:] < 0).all()


@pytest.mark.parametrize("force", ["forcevla", "tavla"])
def test_the_force_path_changes_nothing_at_init_and_is_wired(force):
    m = tiny_vla(force)
    b = batch(m.config)
    other = dict(b, wrench_window=b["wrench_window"] * 5 + 3)
    noise = torch.randn(4, m.config.chunk_len, m.config.z_dim)
    keys = ("latents", "task_id", "instr_tokens", "proprio", "wrench_window")
    with torch.no_grad():          # a trained-like model: open the AdaLN-Zero gates and outputs
        for block in [*m.prefix_blocks, *m.blocks]:
            block.adaLN_modulation[-1].weight.normal_(std=0.1)
        for block in m.blocks:
            block.cross_attn.proj.weight.normal_(std=0.1)
        m.final_layer.linear.weight.normal_(std=0.1)
    a0, _ = m.sample(*(b[k] for k in keys), steps=2, noise=noise)
    a1, _ = m.sample(*(other[k] for k in keys), steps=2, noise=noise)
    torch.testing.assert_close(a0, a1, rtol=0, atol=0)                 # the wrench is ignored at init
    layer = m.force_token if force == "forcevla" else m.history_mlp[-1]
    torch.nn.init.normal_(layer.weight)                                # once the force path has learned ...
    a0, _ = m.sample(*(b[k] for k in keys), steps=2, noise=noise)
    a1, _ = m.sample(*(other[k] for k in keys), steps=2, noise=noise)
    assert not torch.allclose(a0, a1)                                  # ... the wrench changes the chunk


#################################################################################
#                  Training through the CLI, the policy, the runtime            #
#################################################################################

@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A synthetic store, stage 0, GE-Act (stages 1-2 with every force part off) and the three VLAs."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("vla")
    write_synthetic_store(tmp / "store", tasks=TASKS, seeds=(0, 1, 2, 9), frames=40)
    for stage in ("ae", "video", "action"):
        o = RunOptions(stage=stage, preset="tiny", data=str(tmp / "store"), out=str(tmp / "run"), overrides=FAST,
                       use_force_obs=False, predict_wrench=False, run_name="ge_act" if stage == "action" else None)
        run_stage(build_stage(o), o.run_dir, progress=False)
    for force in VARIANTS:
        assert cli.main(["train", "--stage", "vla", "--vla-force", force, "--preset", "tiny", "--data",
                         str(tmp / "store"), "--out", str(tmp / "run"), "--no-progress", "--threads", "1",
                         "--steps", "6", "--ckpt-every", "3", "--log-every", "1"]) == 0
    return tmp


def obs_from_store(tmp, t=10):
    from fawam.data.store import EpisodeStore, load_episode
    from fawam.data.windows import EpisodeTimeline

    ep = load_episode(EpisodeStore(tmp / "store").episodes("wipe_vase")[-1])
    tl = EpisodeTimeline.from_episode(ep)
    return {"images": {c: v[t] for c, v in ep.images().items()}, "wrench": tl.wrench_window(t).astype(np.float32),
            "proprio": ep.frames["proprio"][t], "instruction": ep.meta["instruction"]}


@pytest.mark.parametrize("force", VARIANTS)
def test_fawam_train_stage_vla_writes_a_checkpoint_the_policy_loader_recognises(trained, force):
    path = trained / "run" / f"vla_{force}" / "final"
    cfg = read_config(path)
    assert cfg["stage"] == cfg["policy_type"] == "vla" and cfg["model"]["vla"]["force"] == force and cfg["step"] == 6
    assert set(cfg["modules"]) == {"autoencoder", "vla"}
    assert cfg["data"]["heldout_seeds"] == {t: [9] for t in TASKS}           # FAWAM's split
    assert cfg["sources"]["ae"]["weights"] == read_config(trained / "run" / "ae" / "final")["modules"]["autoencoder"]
    policy = load_policy(str(path), env=None)
    assert isinstance(policy, VlaPolicy)
    policy.reset(seed=3)
    actions, wrench = policy.predict_chunk(obs_from_store(trained))
    assert actions.shape == (8, 6) and np.isfinite(actions).all()
    assert (wrench is not None) == (force == "tavla")
    policy.reset(seed=3)
    np.testing.assert_array_equal(policy.predict_chunk(obs_from_store(trained))[0], actions)   # seeded


@pytest.mark.parametrize("force", ["none", "tavla"])
def test_fawam_serve_builds_a_vla_checkpoint_with_its_metadata(trained, force):
    from fawam.serving.command import build

    path = trained / "run" / f"vla_{force}" / "final"
    new, meta, spec = build(str(path))
    assert meta["predicts_wrench"] == (force == "tavla") and meta["chunk_len"] == 8
    assert meta["suite_version"] == read_config(path)["data"].get("suite_version", "v0")
    actions, wrench = new().predict_chunk(obs_from_store(trained))
    assert actions.shape == (8, 6) and (wrench is not None) == (force == "tavla")


@pytest.mark.parametrize("force, ignores", [("none", True), ("forcevla", False)])
def test_a_vision_only_vla_ignores_the_wrench(trained, force, ignores):
    policy = VlaPolicy.from_pretrained(trained / "run" / f"vla_{force}" / "final")
    obs = obs_from_store(trained)
    pushed = dict(obs, wrench=obs["wrench"] + np.array([3.0, -2.0, 6.0, 0.1, 0.1, 0.0], np.float32))
    chunks = []
    for o in (obs, pushed):
        policy.reset(seed=0)
        chunks.append(policy.predict_chunk(o)[0])
    assert np.array_equal(chunks[0], chunks[1]) == ignores


def test_ge_act_is_fawam_without_force_parts_and_loads_through_the_policy_loader(trained):
    path = trained / "run" / "ge_act" / "final"
    cfg = read_config(path)
    assert cfg["model"]["action"]["use_force_obs"] is False and cfg["model"]["action"]["predict_wrench"] is False
    policy = load_policy(str(path), env=None)
    assert isinstance(policy, FawamPolicy) and policy.action.force_encoder is None
    actions, wrench = policy.predict_chunk(obs_from_store(trained))
    assert actions.shape == (8, 6) and np.isfinite(actions).all() and wrench is None


class Tape:
    def __init__(self, inner):
        self.inner, self.chunks = inner, []

    def reset(self, seed=None):
        self.inner.reset(seed)

    def predict_chunk(self, obs):
        out = self.inner.predict_chunk(obs)
        self.chunks.append(out)
        return out


@pytest.mark.parametrize("force", ["forcevla", "tavla"])
def test_a_trained_vla_runs_through_the_control_loop_on_a_sim_task(trained, force):
    from fawam.runtime import ControlLoop, RuntimeConfig
    from fawam.sim import make_env
    from fawam.sim.robot_io import SimRobot

    # The synthetic store is not the simulator's distribution: the plausibility check is off here.
    policy = Tape(VlaPolicy.from_pretrained(trained / "run" / f"vla_{force}" / "final", input_limit_scales=math.inf))
    env = make_env("erase_whiteboard", render=True, image_width=128, image_height=96)
    with ControlLoop(SimRobot(env), policy, None, RuntimeConfig(chunk_len=8)) as loop:
        summary = loop.run(seed=0, duration_s=1.0).summary
    assert summary["chunks"]["applied"] >= 3 and len(policy.chunks) >= 3
    for actions, wrench in policy.chunks:
        assert actions.shape == (8, 6) and np.isfinite(actions).all()
        assert (wrench is not None) == (force == "tavla")


def test_the_small_vlas_have_about_fawams_trained_parameters():
    from fawam.models import ActionDiT, VideoDiT
    from fawam.presets import model_preset

    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    fawam = model_preset("small")
    reference = count(VideoDiT(fawam.video)) + count(ActionDiT(fawam.action))
    for force in VARIANTS:
        n = count(Vla(vla_preset("small", force, WINDOW_PRESETS["small"]).vla))
        assert 0.8 < n / reference < 1.1, (force, n, reference)


def test_the_vla_stage_names_the_missing_autoencoder_stage(tmp_path, capsys):
    write_synthetic_store(tmp_path / "store", tasks=TASKS[:1], seeds=(0, 9), frames=20)
    assert cli.main(["train", "--stage", "vla", "--preset", "tiny", "--data", str(tmp_path / "store"),
                     "--out", str(tmp_path / "run"), "--no-progress", "--threads", "1"]) == 2
    assert "needs the 'ae' stage's checkpoint" in capsys.readouterr().err
