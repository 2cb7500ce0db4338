"""FawamPolicy (src/fawam/policies): input checks, memory across calls, normalisation outside the
networks, seeded sampling, refusal of checkpoints that do not fit. Untrained tiny models, no store."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from fawam.data.normalize import Normalizer, Stats
from fawam.presets import model_preset
from fawam.policies.checkpoint import CheckpointMismatchError, save_pretrained
from fawam.policies.fawam_policy import FawamPolicy, build_models
from fawam.presets import WINDOW_PRESETS

torch.set_num_threads(1)
INSTRUCTION = "erase the ink from the whiteboard"


def make_policy(memory_frames=1, predict_wrench=True, seed=0):
    p = model_preset("tiny")
    p.video = dataclasses.replace(p.video, memory_frames=memory_frames)
    p.action = dataclasses.replace(p.action, predict_wrench=predict_wrench)
    w = dataclasses.replace(WINDOW_PRESETS["tiny"], memory_frames=memory_frames)
    rng = np.random.default_rng(0)
    # centres spread over the dimensions, a few tens of scales at most from make_obs's N(0, 1) values
    stats = lambda d, scale: Stats.of(rng.normal(0, scale, (200, d)) + scale * np.arange(d))  # noqa: E731
    norm = Normalizer({"latent": stats(8, 1.0), "action": stats(6, 0.01), "proprio": stats(12, 0.1),
                       "wrench": stats(6, 3.0)})
    torch.manual_seed(seed)
    models = build_models(p)
    with torch.no_grad():                                               # make zero-initialised outputs act
        for m in models.values():
            for prm in m.parameters():
                prm.add_(0.05 * torch.randn_like(prm))
    return FawamPolicy(p, w, norm, {"erase_whiteboard": INSTRUCTION}, models, action_steps=3)


def make_obs(seed=0):
    rng = np.random.default_rng(seed)
    return {"images": {c: rng.integers(0, 256, (96, 128, 3), dtype=np.uint8) for c in ("wrist", "front", "top")},
            "wrench": rng.normal(size=(60, 6)).astype(np.float32), "proprio": rng.normal(size=12).astype(np.float32),
            "instruction": INSTRUCTION}


@pytest.fixture(scope="module")
def policy():
    return make_policy()


def test_a_chunk_is_T_target_poses_and_T_wrenches_in_physical_units(policy):
    policy.reset()
    actions, wrench = policy.predict_chunk(make_obs())
    assert actions.shape == (8, 6) and wrench.shape == (8, 6)
    assert actions.dtype == np.float64 and np.all(np.isfinite(actions)) and np.all(np.isfinite(wrench))


def test_normalisation_is_undone_outside_the_network_and_deltas_are_added_to_the_current_pose(policy, monkeypatch):
    obs = make_obs()
    z = torch.zeros(1, 8, 6)
    monkeypatch.setattr(policy.action, "sample", lambda *a, **k: (z, z))    # the network says "the mean"
    policy.reset()
    actions, wrench = policy.predict_chunk(obs)
    n = policy.normalizer
    np.testing.assert_allclose(actions, np.tile(n.stats["action"].mean + obs["proprio"][:6], (8, 1)), rtol=1e-6)
    np.testing.assert_allclose(wrench, np.tile(n.stats["wrench"].mean, (8, 1)), rtol=1e-6)


def test_inputs_reach_the_network_normalised(policy, monkeypatch):
    seen = {}
    sample = policy.action.sample

    def spy(hidden, proprio, wrench_window, **kw):
        seen.update(proprio=proprio, wrench=wrench_window)
        return sample(hidden, proprio, wrench_window, **kw)

    monkeypatch.setattr(policy.action, "sample", spy)
    obs = make_obs()
    policy.reset()
    policy.predict_chunk(obs)
    n = policy.normalizer
    np.testing.assert_allclose(seen["proprio"][0].numpy(), n.normalize("proprio", obs["proprio"].astype(np.float64)),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(seen["wrench"][0].numpy(), n.normalize("wrench", obs["wrench"].astype(np.float64)),
                               rtol=1e-5, atol=1e-5)


def test_the_k_frame_memory_holds_the_last_k_calls_and_reset_clears_it(monkeypatch):
    policy = make_policy(memory_frames=2)
    seen = []
    hidden_states = policy.video.hidden_states
    monkeypatch.setattr(policy.video, "hidden_states", lambda memory, *a, **k: seen.append(memory.clone()) or
                        hidden_states(memory, *a, **k))
    a, b, c = make_obs(1), make_obs(2), make_obs(3)
    lat = {k: policy.encode_images(o["images"]) for k, o in (("a", a), ("b", b), ("c", c))}
    policy.reset()
    for o in (a, b, c):
        policy.predict_chunk(o)
    assert seen[0].shape == (1, 3, 2, 8, 12, 16)                        # [B, V, K, C, h, w]
    expect = [("a", "a"), ("a", "b"), ("b", "c")]                       # the first frame fills the memory
    for mem, (old, new) in zip(seen, expect):
        assert torch.equal(mem[0, :, 0], lat[old]) and torch.equal(mem[0, :, 1], lat[new])
    policy.reset()
    policy.predict_chunk(c)
    assert torch.equal(seen[-1][0, :, 0], lat["c"]) and torch.equal(seen[-1][0, :, 1], lat["c"])


def test_reset_reseeds_sampling_so_the_same_observations_give_the_same_chunk(policy):
    obs = make_obs()
    policy.reset(seed=5)
    first = policy.predict_chunk(obs)[0]
    policy.reset(seed=5)
    assert np.array_equal(policy.predict_chunk(obs)[0], first)
    policy.reset(seed=6)
    assert not np.array_equal(policy.predict_chunk(obs)[0], first)


def test_without_joint_wrench_prediction_the_wrench_chunk_is_none():
    actions, wrench = make_policy(predict_wrench=False).predict_chunk(make_obs())
    assert actions.shape == (8, 6) and wrench is None


@pytest.mark.parametrize("change,message", [
    (lambda o: o.pop("wrench"), r"missing key\(s\) \['wrench'\]"),
    (lambda o: o.pop("images"), r"missing key\(s\) \['images'\]"),
    (lambda o: o["images"].pop("front"), r"obs\['images'\] is missing camera\(s\) \['front'\]"),
    (lambda o: o.update(wrench=np.zeros((30, 6))), r"obs\['wrench'\] has shape \(30, 6\), expected \(60, 6\)"),
    (lambda o: o.update(proprio=np.zeros(9)), r"obs\['proprio'\] has shape \(9,\), expected \(12,\)"),
    (lambda o: o["images"].update(top=np.zeros((96, 128), np.uint8)), r"obs\['images'\]\['top'\] has shape"),
    (lambda o: o["wrench"].__setitem__((3, 2), np.nan), r"obs\['wrench'\] contains NaN"),
    (lambda o: o["proprio"].__setitem__(0, np.inf), r"obs\['proprio'\] contains NaN or inf"),
    (lambda o: o["images"].update(wrist=np.full((96, 128, 3), np.nan)), r"obs\['images'\]\['wrist'\] contains NaN"),
    (lambda o: o["images"].update(wrist=np.full((96, 128, 3), 7.0)), r"obs\['images'\]\['wrist'\] is float outside"),
    (lambda o: o.update(instruction="fold the laundry"), r"obs\['instruction'\] 'fold the laundry' is not one"),
    (lambda o: o.update(instruction=3), r"obs\['instruction'\] must be a non-empty string"),
])
def test_bad_observations_raise_errors_naming_the_key(policy, change, message):
    obs = make_obs()
    change(obs)
    with pytest.raises(ValueError, match=message):
        policy.predict_chunk(obs)


def test_a_bad_observation_leaves_the_memory_untouched():
    policy = make_policy(memory_frames=2)
    policy.reset()
    policy.predict_chunk(make_obs(1))
    bad = make_obs(2)
    bad["wrench"][0, 0] = np.nan
    with pytest.raises(ValueError):
        policy.predict_chunk(bad)
    assert len(policy._memory) == 1


def save_policy(policy, path, stage="action"):
    config = {"stage": stage, "preset": "tiny", "model": policy.preset.to_dict(), "windows": policy.windows.to_dict(),
              "instructions": policy.instructions, "sampling": {"action_steps": 3}}
    save_pretrained(path, config, {"autoencoder": policy.autoencoder, "video": policy.video, "action": policy.action},
                    policy.normalizer)
    return path


def test_from_pretrained_round_trips_and_refuses_checkpoints_of_another_config(policy, tmp_path):
    path = save_policy(policy, tmp_path / "ok")
    loaded = FawamPolicy.from_pretrained(path)
    obs = make_obs()
    policy.reset(seed=0)
    loaded.reset(seed=0)
    assert np.array_equal(policy.predict_chunk(obs)[0], loaded.predict_chunk(obs)[0])

    # config.json claims another decoder width than the weights have.
    cfg = json.loads((path / "config.json").read_text())
    cfg["model"]["action"]["hidden_dim"] = 32
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="does not fit this configuration.*Nothing was loaded"):
        FawamPolicy.from_pretrained(path)

    # A video-stage checkpoint is not a policy.
    with pytest.raises(CheckpointMismatchError, match="'video'-stage checkpoint"):
        FawamPolicy.from_pretrained(save_policy(policy, tmp_path / "video", stage="video"))

    # Windows that do not match the model sizes.
    bad = save_policy(policy, tmp_path / "bad_windows")
    cfg = json.loads((bad / "config.json").read_text())
    cfg["windows"]["chunk_len"] = 30
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="chunk_len"):
        FawamPolicy.from_pretrained(bad)
    with pytest.raises(FileNotFoundError, match="not a checkpoint"):
        FawamPolicy.from_pretrained(tmp_path / "nowhere")
