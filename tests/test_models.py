"""Behaviour of the model layer (src/fawam/models): flow matching, the three stages, presets.

Everything runs on the tiny preset, one CPU thread, in well under a minute.
"""

import dataclasses
import json

import pytest
import torch

from fawam.models import ActionDiT, ConvAutoencoder, ForceEncoder, VideoDiT
from fawam.models.flow import euler_sample, flow_loss, interpolate, sample_alpha, velocity_target
from fawam.models.layers import DiTBlock, modulate
from fawam.presets import MODEL_PRESETS, ModelPreset, model_preset

torch.set_num_threads(1)


def tiny():
    return model_preset("tiny")


def randomise_(model, skip=(), std=0.1, seed=0):
    """Perturb every parameter except those named in `skip`, so zero-inits no longer hide paths."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if not any(name.startswith(s) for s in skip):
                p.add_(std * torch.randn(p.shape, generator=g))


def video_batch(cfg, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    C, (h, w) = cfg.latent_channels, cfg.latent_hw
    memory = torch.randn(B, cfg.num_views, cfg.memory_frames, C, h, w, generator=g)
    future = torch.randn(B, cfg.num_views, cfg.future_frames, C, h, w, generator=g)
    task_id = torch.randint(0, cfg.num_tasks, (B,), generator=g)
    instr = torch.randint(0, cfg.vocab_size, (B, 5), generator=g)
    instr[:, -1] = 0                                                    # padding
    return memory, future, task_id, instr


def action_batch(cfg, B=2, n_video_tokens=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    T = cfg.chunk_len
    return dict(
        video_hidden=[torch.randn(B, n_video_tokens, cfg.video_dim, generator=g) for _ in range(cfg.depth)],
        proprio=torch.randn(B, cfg.proprio_dim, generator=g),
        wrench_window=torch.randn(B, cfg.force.window, cfg.force.wrench_dim, generator=g),
        actions=torch.randn(B, T, cfg.action_dim, generator=g),
        future_wrench=torch.randn(B, T, cfg.wrench_dim, generator=g),
    )


#################################################################################
#                                 Flow matching                                 #
#################################################################################

def test_interpolation_is_noise_at_alpha_0_and_data_at_alpha_1():
    x1, eps = torch.randn(3, 4, 5), torch.randn(3, 4, 5)
    assert torch.equal(interpolate(x1, eps, torch.zeros(3)), eps)
    assert torch.equal(interpolate(x1, eps, torch.ones(3)), x1)


def test_velocity_target_is_the_alpha_derivative_of_the_interpolation():
    x1, eps, a = (torch.rand(*shape, dtype=torch.float64) for shape in [(3, 7), (3, 7), (3,)])
    d = 1e-4
    finite_diff = (interpolate(x1, eps, a + d) - interpolate(x1, eps, a)) / d
    assert torch.allclose(finite_diff, velocity_target(x1, eps), atol=1e-6)


def test_alpha_samples_lie_in_unit_interval_and_logit_normal_concentrates_mid_range():
    g = torch.Generator().manual_seed(0)
    uni = sample_alpha(20000, g, "uniform")
    logit = sample_alpha(20000, g, "logit_normal")
    for a in (uni, logit):
        assert a.min() >= 0 and a.max() <= 1
    edge = lambda a: ((a < 0.1) | (a > 0.9)).float().mean()  # noqa: E731
    assert edge(logit) < 0.5 * edge(uni)
    with pytest.raises(ValueError):
        sample_alpha(4, g, "beta")


def test_masked_flow_loss_ignores_padded_steps():
    pred, target = torch.zeros(2, 4, 3), torch.zeros(2, 4, 3)
    target[:, 3] = 100.0                                                # only the padded step is wrong
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 0]])
    assert flow_loss(pred, target, mask) == 0
    assert flow_loss(pred, target) > 0


def test_euler_sampler_steps_from_noise_at_alpha_0_towards_data():
    seen = []
    euler_sample(lambda x, a: seen.append(a[0].item()) or torch.zeros_like(x), (2, 3), steps=4)
    assert seen == [0.0, 0.25, 0.5, 0.75]


@pytest.mark.parametrize("mu,s", [([1.5], [0.5]), ([2.0, -1.0], [0.5, 1.5])])
def test_euler_sampler_with_analytic_velocity_recovers_target_gaussian(mu, s):
    # Flow N(0, I) -> N(mu, diag(s^2)). With x_a = a x1 + (1-a) eps the marginal velocity is
    # E[x1 - eps | x_a = x] = mu + (a s^2 - (1 - a)) / (a^2 s^2 + (1 - a)^2) * (x - a mu).
    mu, s = torch.tensor(mu, dtype=torch.float64), torch.tensor(s, dtype=torch.float64)

    def velocity(x, a):
        a = a[:, None]
        return mu + (a * s**2 - (1 - a)) / (a**2 * s**2 + (1 - a) ** 2) * (x - a * mu)

    g = torch.Generator().manual_seed(0)
    x = euler_sample(velocity, (20000, len(mu)), steps=100, generator=g, dtype=torch.float64)
    assert torch.allclose(x.mean(0), mu, atol=0.05)
    assert torch.allclose(x.std(0), s, atol=0.05)


#################################################################################
#                                   Layers                                      #
#################################################################################

def test_modulate_broadcasts_one_modulation_per_sample_over_tokens():
    x, shift, scale = torch.randn(2, 5, 4), torch.randn(2, 4), torch.randn(2, 4)
    assert torch.allclose(modulate(x, shift, scale), modulate(x, shift[:, None].expand(2, 5, 4), scale[:, None].expand(2, 5, 4)))


def test_dit_block_is_the_identity_when_its_modulation_is_zero():
    block = DiTBlock(16, 2)
    x = torch.randn(2, 6, 16)
    torch.nn.init.zeros_(block.adaLN_modulation[-1].weight)
    torch.nn.init.zeros_(block.adaLN_modulation[-1].bias)
    assert torch.equal(block(x, block.modulation(torch.randn(2, 16))), x)


#################################################################################
#                                Autoencoder                                    #
#################################################################################

@pytest.mark.parametrize("H,W", [(96, 128), (192, 256)])
def test_autoencoder_maps_images_to_8x_smaller_latents_and_back(H, W):
    ae = ConvAutoencoder(tiny().autoencoder)
    images = torch.randint(0, 256, (2, 3, H, W), dtype=torch.uint8)
    z = ae.encode(images)
    assert z.shape == (2, *ae.latent_shape(H, W)) == (2, 8, H // 8, W // 8)
    out = ae.decode(z)
    assert out.shape == (2, 3, H, W) and out.min() >= 0 and out.max() <= 1
    with pytest.raises(ValueError, match="not divisible"):
        ae.latent_shape(100, 128)


def test_uint8_and_unit_float_images_give_the_same_latents():
    ae = ConvAutoencoder(tiny().autoencoder)
    images = torch.randint(0, 256, (1, 3, 96, 128), dtype=torch.uint8)
    assert torch.allclose(ae.encode(images), ae.encode(images.float() / 255), atol=1e-5)


#################################################################################
#                                 Video DiT                                     #
#################################################################################

def test_video_dit_predicts_future_frames_only_and_one_hidden_state_per_block():
    cfg = tiny().video
    model = VideoDiT(cfg)
    memory, future, task_id, instr = video_batch(cfg)
    v, hidden = model(future, torch.rand(2), memory, task_id, instr, return_hidden=True)
    assert v.shape == future.shape                                     # [B, V, H, C, h, w]
    n_tokens = cfg.num_views * (cfg.memory_frames + cfg.future_frames) * model.num_patches
    assert len(hidden) == cfg.depth
    assert all(h.shape == (2, n_tokens, cfg.hidden_dim) for h in hidden)


def test_memory_frames_are_conditioned_as_clean_data_whatever_the_flow_time():
    cfg = tiny().video
    model = VideoDiT(cfg)
    task_id, K = torch.tensor([0, 1]), cfg.memory_frames
    c_lo = model.frame_conditioning(torch.full((2,), 0.1), task_id)
    c_hi = model.frame_conditioning(torch.full((2,), 0.9), task_id)
    assert torch.equal(c_lo[:, :K], c_hi[:, :K])
    assert torch.allclose(c_lo[:, :K], (model.t_embedder(torch.ones(2)) + model.task_embed(task_id))[:, None])
    assert not torch.allclose(c_lo[:, K:], c_hi[:, K:])


def test_video_loss_feeds_memory_un_noised_and_only_the_future_interpolated():
    cfg = tiny().video
    model = VideoDiT(cfg)
    memory, future, task_id, instr = video_batch(cfg)
    alpha, noise = torch.tensor([0.3, 0.7]), torch.randn_like(future)
    seen, forward = {}, model.forward

    def spy(x_noisy, a, mem, *args, **kw):
        seen.update(x_noisy=x_noisy, memory=mem)
        return forward(x_noisy, a, mem, *args, **kw)

    model.forward = spy
    model.loss(memory, future, task_id, instr, alpha=alpha, noise=noise)
    assert torch.equal(seen["memory"], memory)
    assert torch.equal(seen["x_noisy"], interpolate(future, noise, alpha))


def test_memory_token_outputs_do_not_enter_the_video_loss():
    cfg = tiny().video
    model = VideoDiT(cfg)
    randomise_(model)                                                   # non-zero output layer
    memory, future, task_id, instr = video_batch(cfg)
    kw = dict(alpha=torch.tensor([0.3, 0.7]), noise=torch.randn_like(future))
    base = model.loss(memory, future, task_id, instr, **kw)
    K = cfg.memory_frames

    def corrupt(frames):                                               # hook on the last block's output
        def hook(module, inputs, out):                                 # out [B, V, F, P, D]
            out = out.clone()
            out[:, :, frames] += 10.0 * torch.randn_like(out[:, :, frames])
            return out
        return model.blocks[-1].register_forward_hook(hook)

    handle = corrupt(slice(0, K))
    assert torch.equal(model.loss(memory, future, task_id, instr, **kw), base)
    handle.remove()
    handle = corrupt(slice(K, None))                                   # the same on future tokens matters
    assert not torch.allclose(model.loss(memory, future, task_id, instr, **kw), base)
    handle.remove()


@pytest.mark.parametrize("depth,mixes", [(2, False), (3, True)])
def test_views_interact_only_through_every_third_cross_view_block(depth, mixes):
    cfg = dataclasses.replace(tiny().video, depth=depth, cross_view_every=3)
    model = VideoDiT(cfg)
    randomise_(model)
    memory, future, task_id, instr = video_batch(cfg)
    alpha = torch.tensor([0.5, 0.5])
    out = model(future, alpha, memory, task_id, instr)
    memory2 = memory.clone()
    memory2[:, 0] += 1.0                                                # change the wrist view only
    out2 = model(future, alpha, memory2, task_id, instr)
    assert not torch.allclose(out[:, 0], out2[:, 0])
    assert torch.allclose(out[:, 1:], out2[:, 1:], atol=1e-6) != mixes


def test_video_dit_overfits_one_batch():
    torch.manual_seed(0)
    cfg = tiny().video
    model = VideoDiT(cfg)
    memory, future, task_id, instr = video_batch(cfg)
    kw = dict(alpha=torch.tensor([0.2, 0.6]), noise=torch.randn_like(future))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(300):
        loss = model.loss(memory, future, task_id, instr, **kw)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


#################################################################################
#                         Force encoder and action decoder                      #
#################################################################################

def test_force_encoder_maps_a_60x6_window_to_one_contact_feature():
    cfg = tiny().action.force
    enc = ForceEncoder(cfg)
    assert enc(torch.randn(3, 60, 6)).shape == (3, cfg.out_dim)
    assert sum(isinstance(m, torch.nn.Linear) for m in enc.modules()) == 3
    with pytest.raises(ValueError, match="expected"):
        enc(torch.randn(3, 30, 6))


def test_force_path_changes_nothing_at_init():
    cfg = tiny().action
    model = ActionDiT(cfg)
    # Everything but the zero-initialised last layers of MLP_f is made non-trivial, so the
    # equality below is about the force path only (and not a zero output layer).
    last = tuple(f"force_mlps.{i}.2" for i in range(cfg.depth))
    randomise_(model, skip=last)
    b = action_batch(cfg)
    z = torch.randn(2, cfg.chunk_len, cfg.z_dim)
    alpha = torch.tensor([0.3, 0.8])
    run = lambda w: model(z, alpha, b["video_hidden"], b["proprio"], w)  # noqa: E731
    without = run(None)
    assert without.abs().sum() > 0
    assert torch.equal(run(b["wrench_window"]), without)
    assert torch.equal(run(torch.zeros_like(b["wrench_window"])), without)
    with torch.no_grad():
        for mlp in model.force_mlps:
            mlp[-1].weight.normal_(std=0.1)
    assert not torch.allclose(run(b["wrench_window"]), without)        # a trained force path does act


def test_force_offset_gradients_reach_the_last_layer_after_one_step_and_the_first_after_two():
    # Zero init of the output projection and of MLP_f's last layer means gradient arrives in
    # stages: step 0 only the output layer learns; then MLP_f's last layer; then its first.
    torch.manual_seed(0)
    cfg = tiny().action
    model = ActionDiT(cfg)
    b = action_batch(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    mlp = model.force_mlps[0]
    grads = []
    for _ in range(3):
        opt.zero_grad()
        model.loss(b["actions"], b["video_hidden"], b["proprio"], b["wrench_window"], b["future_wrench"])["loss"].backward()
        grads.append((mlp[0].weight.grad.abs().sum().item(), mlp[2].weight.grad.abs().sum().item()))
        opt.step()
    assert grads[0] == (0.0, 0.0)
    assert grads[1][0] == 0.0 and grads[1][1] > 0
    assert grads[2][0] > 0 and grads[2][1] > 0
    assert model.force_encoder.net[1].weight.grad.abs().sum() > 0      # Enc_f trains with the decoder


def test_action_decoder_refuses_video_hidden_states_with_another_block_count():
    cfg = tiny().action
    model = ActionDiT(cfg)
    b = action_batch(cfg)
    z = torch.randn(2, cfg.chunk_len, cfg.z_dim)
    with pytest.raises(ValueError, match="one action block per video block"):
        model(z, torch.rand(2), b["video_hidden"][:-1], b["proprio"], b["wrench_window"])


def test_obs_switch_off_removes_the_force_encoder_and_offsets_and_ignores_wrench():
    cfg = tiny().action
    full, no_obs = ActionDiT(cfg), ActionDiT(dataclasses.replace(cfg, use_force_obs=False))
    force_params = {n for n, _ in full.named_parameters()} - {n for n, _ in no_obs.named_parameters()}
    assert force_params and all(n.startswith(("force_encoder.", "force_mlps.")) for n in force_params)
    assert not any("force" in n for n, _ in no_obs.named_parameters())
    randomise_(no_obs)
    b = action_batch(cfg)
    z, alpha = torch.randn(2, cfg.chunk_len, cfg.z_dim), torch.rand(2)
    out = no_obs(z, alpha, b["video_hidden"], b["proprio"], b["wrench_window"])
    assert torch.equal(out, no_obs(z, alpha, b["video_hidden"], b["proprio"], 3 * b["wrench_window"]))


@pytest.mark.parametrize("entry", ["token", "both"])
def test_c_t_as_a_token_is_one_more_token_that_the_reading_moves(entry):
    cfg = dataclasses.replace(tiny().action, force_entry=entry)
    model = ActionDiT(cfg)
    names = {n for n, _ in model.named_parameters()}
    assert any(n.startswith("force_token.") for n in names)
    assert any(n.startswith("force_mlps.") for n in names) == (entry == "both")
    assert model.pos_embed.shape[0] == cfg.chunk_len + 2
    randomise_(model)
    b = action_batch(cfg)
    z, alpha = torch.randn(2, cfg.chunk_len, cfg.z_dim), torch.rand(2)
    run = lambda w: model(z, alpha, b["video_hidden"], b["proprio"], w)  # noqa: E731
    out = run(b["wrench_window"])
    assert out.shape == (2, cfg.chunk_len, cfg.z_dim) and not torch.allclose(out, run(3 * b["wrench_window"]))
    actions, wrench = model.sample(b["video_hidden"], b["proprio"], b["wrench_window"], steps=2)
    assert actions.shape == (2, cfg.chunk_len, cfg.action_dim) and wrench.shape == (2, cfg.chunk_len, 6)
    with pytest.raises(ValueError, match="force_entry"):
        dataclasses.replace(cfg, force_entry="cross")
    plain = ActionDiT(dataclasses.replace(cfg, use_force_obs=False))     # no "Obs": no token either
    assert plain.pos_embed.shape[0] == cfg.chunk_len + 1 and not any("force" in n for n, _ in plain.named_parameters())


def test_pre_switch_off_predicts_actions_only_and_drops_the_force_loss():
    cfg = dataclasses.replace(tiny().action, lambda_force=2.0)
    b = action_batch(cfg)
    args = (b["actions"], b["video_hidden"], b["proprio"], b["wrench_window"])

    pre = ActionDiT(cfg)
    randomise_(pre)
    losses = pre.loss(*args, b["future_wrench"], generator=torch.Generator().manual_seed(0))
    assert torch.allclose(losses["loss"], losses["action"] + 2.0 * losses["force"])
    actions, wrench = pre.sample(b["video_hidden"], b["proprio"], b["wrench_window"], steps=2)
    assert actions.shape == (2, cfg.chunk_len, cfg.action_dim) and wrench.shape == (2, cfg.chunk_len, 6)

    no_pre = ActionDiT(dataclasses.replace(cfg, predict_wrench=False))
    assert no_pre.final_layer.linear.out_features == cfg.action_dim
    assert pre.final_layer.linear.out_features == cfg.action_dim + 6   # one joint projection
    randomise_(no_pre)
    losses = no_pre.loss(*args, generator=torch.Generator().manual_seed(0))
    assert "force" not in losses and torch.equal(losses["loss"], losses["action"])
    actions, wrench = no_pre.sample(b["video_hidden"], b["proprio"], b["wrench_window"], steps=2)
    assert actions.shape == (2, cfg.chunk_len, cfg.action_dim) and wrench is None


def test_sampling_projects_the_video_context_once_per_chunk_not_per_flow_step():
    cfg = tiny().action
    model = ActionDiT(cfg)
    b = action_batch(cfg)
    calls = []
    for block in model.blocks:
        block.cross_attn.kv.register_forward_hook(lambda *_: calls.append(1))
    model.sample(b["video_hidden"], b["proprio"], b["wrench_window"], steps=10)
    assert len(calls) == cfg.depth


def test_sampling_is_reproducible_with_a_seeded_generator():
    cfg = tiny().action
    model = ActionDiT(cfg)
    randomise_(model)
    b = action_batch(cfg)
    run = lambda: model.sample(b["video_hidden"], b["proprio"], b["wrench_window"], steps=3,  # noqa: E731
                               generator=torch.Generator().manual_seed(7))
    assert torch.equal(run()[0], run()[0])


def test_action_decoder_overfits_one_batch():
    torch.manual_seed(0)
    cfg = tiny().action
    model = ActionDiT(cfg)
    b = action_batch(cfg, B=4)
    z_shape = (4, cfg.chunk_len, cfg.z_dim)
    kw = dict(alpha=torch.tensor([0.1, 0.4, 0.6, 0.9]), noise=torch.randn(z_shape))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(300):
        loss = model.loss(b["actions"], b["video_hidden"], b["proprio"], b["wrench_window"], b["future_wrench"], **kw)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_video_hidden_states_drive_the_action_decoder_end_to_end():
    p = tiny()
    video, action = VideoDiT(p.video), ActionDiT(p.action)
    memory, _, task_id, instr = video_batch(p.video)
    hidden = video.hidden_states(memory, task_id, instr, generator=torch.Generator().manual_seed(0))
    b = action_batch(p.action)
    actions, wrench = action.sample(hidden, b["proprio"], b["wrench_window"], steps=2)
    assert actions.shape == (2, p.action.chunk_len, p.action.action_dim) and wrench.shape[-1] == 6


#################################################################################
#                                   Presets                                     #
#################################################################################

@pytest.mark.parametrize("name", sorted(MODEL_PRESETS))
def test_presets_round_trip_through_json(name):
    preset = model_preset(name)
    assert ModelPreset.from_dict(json.loads(json.dumps(preset.to_dict()))) == preset


def test_get_preset_returns_a_private_copy_and_names_the_valid_presets():
    model_preset("tiny").video.depth = 99
    assert model_preset("tiny").video.depth == MODEL_PRESETS["tiny"]().video.depth != 99
    with pytest.raises(ValueError, match="tiny"):
        model_preset("huge")


def test_a_preset_with_mismatched_block_counts_is_refused():
    p = tiny()
    with pytest.raises(ValueError, match="one action block per video block"):
        ModelPreset(p.image_hw, p.autoencoder, p.video, dataclasses.replace(p.action, depth=p.video.depth + 1))


@pytest.mark.parametrize("change,message", [
    (lambda p: dataclasses.replace(p, image_hw=(100, 128)), "not divisible"),
    (lambda p: dataclasses.replace(p, video=dataclasses.replace(p.video, latent_hw=(6, 8))), "latent_hw"),
    (lambda p: dataclasses.replace(p, video=dataclasses.replace(p.video, latent_channels=4)), "latent_channels"),
    (lambda p: dataclasses.replace(p, action=dataclasses.replace(p.action, video_dim=32)), "video_dim"),
    (lambda p: dataclasses.replace(p, action=dataclasses.replace(p.action, num_heads=3)), "num_heads"),
])
def test_presets_whose_stages_do_not_fit_raise_value_errors_naming_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        change(tiny())
