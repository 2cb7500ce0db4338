"""Training windows, normalisation statistics and the latent cache (src/fawam/data)."""

import dataclasses

import numpy as np
import pytest

from fawam.data.instruction import tokenize_instruction
from fawam.data.latents import LatentCache
from fawam.data.normalize import Normalizer, Stats
from fawam.data.recorder import Recorder
from fawam.data.store import load_episode, write_episode
from fawam.data.windows import (EpisodeTimeline, WindowConfig, from_representation, is_heldout, select_episodes,
                                to_representation)
from synthetic_store import synthetic_episode, write_synthetic_store

CFG = WindowConfig(chunk_len=30, memory_frames=2, future_frames=2, memory_stride=30, future_stride=15)


@pytest.fixture(scope="module")
def recorded_rollout(tmp_path_factory):
    """40 steps of the Erase Whiteboard expert (no rendering), recorded by the store's Recorder,
    with the env's own wrench observation kept for every step."""
    from fawam.sim import make_env, make_expert

    env = make_env("erase_whiteboard", render=False)
    expert = make_expert("erase_whiteboard", env, seed=3)
    rec = Recorder(env, seed=3)
    obs, info = env.reset(seed=3)
    expert.reset(obs, info)
    rec(None, None, info)
    obs_wrench = []
    for _ in range(40):
        action = expert.act(obs)
        obs_wrench.append(obs["wrench"].copy())
        obs_next, _, term, trunc, info = env.step(action)
        rec(obs, action, info)
        obs = obs_next
        if term or trunc:
            break
    env.close()
    ep_dict = rec.episode()
    ep_dict["meta"]["success"] = True
    path = write_episode(tmp_path_factory.mktemp("rollout"), ep_dict, fsync=False)
    return load_episode(path), np.stack(obs_wrench)


def test_wrench_window_is_exactly_the_envs_wrench_observation_at_every_frame(recorded_rollout):
    ep, obs_wrench = recorded_rollout
    tl = EpisodeTimeline.from_episode(ep, window=60)
    for t in range(len(obs_wrench)):
        np.testing.assert_array_equal(tl.wrench_window(t).astype(np.float32), obs_wrench[t])
    assert np.all(obs_wrench[0] == 0)                                  # nothing measured before the first step


def test_future_wrench_is_the_last_sample_of_each_actions_period(recorded_rollout):
    ep, obs_wrench = recorded_rollout
    tl = EpisodeTimeline.from_episode(ep, window=60)
    w = tl.window_at(5, CFG)
    # The wrench after action 5+j acted is the newest sample the observation of frame 6+j holds.
    for j in range(min(CFG.chunk_len, len(obs_wrench) - 6)):
        np.testing.assert_array_equal(w["future_wrench"][j].astype(np.float32), obs_wrench[6 + j][-1])
    np.testing.assert_array_equal(w["current_wrench"].astype(np.float32), obs_wrench[5][-1])


def test_action_chunk_is_padded_with_the_last_action_and_masked_past_the_episode_end(recorded_rollout):
    ep, _ = recorded_rollout
    tl = EpisodeTimeline.from_episode(ep)
    n = tl.num_frames
    w = tl.window_at(n - 10, CFG)
    assert w["mask"].tolist() == [1.0] * 10 + [0.0] * 20
    np.testing.assert_array_equal(w["actions_abs"][:10], ep.frames["action"][n - 10:])
    np.testing.assert_array_equal(w["actions_abs"][10:], np.repeat(ep.frames["action"][-1:], 20, 0))
    assert np.all(w["future_idx"] == n - 1)                            # future frames clamp at the last frame


def test_memory_frames_are_one_call_period_apart_and_repeat_frame_0_at_the_start():
    tl = EpisodeTimeline.from_episode(_episode(frames=120))
    assert tl.window_at(0, CFG)["memory_idx"].tolist() == [0, 0]
    assert tl.window_at(45, CFG)["memory_idx"].tolist() == [15, 45]
    assert tl.window_at(45, CFG)["future_idx"].tolist() == [60, 75]


def test_delta_representation_is_relative_to_the_current_pose_and_inverts_exactly():
    ep = _episode()
    tl = EpisodeTimeline.from_episode(ep)
    w = tl.window_at(3, CFG)
    pose = ep.frames["proprio"][3, :6]
    np.testing.assert_allclose(w["actions"], w["actions_abs"] - pose)
    assert np.allclose(w["actions"][:, 2], w["actions_abs"][:, 2] - pose[2])
    np.testing.assert_allclose(from_representation(w["actions"], pose, "delta"), w["actions_abs"], atol=1e-12)
    absolute = dataclasses.replace(CFG, action_repr="absolute")
    np.testing.assert_array_equal(tl.window_at(3, absolute)["actions"], w["actions_abs"])
    with pytest.raises(ValueError, match="representation"):
        to_representation(w["actions_abs"], pose, "quaternion")


def test_held_out_split_is_by_seed_disjoint_and_skips_failed_episodes(tmp_path):
    write_synthetic_store(tmp_path, tasks=("erase_whiteboard", "wipe_vase"), seeds=(0, 1, 9, 19, 4), frames=8,
                          failed_seeds=(4,))
    train = select_episodes(tmp_path, "train", CFG)
    held = select_episodes(tmp_path, "heldout", CFG)
    assert sorted({r.seed for r in train}) == [0, 1]                   # seed 4 failed: not used
    assert sorted({r.seed for r in held}) == [9, 19]
    assert {r.task for r in train} == {"erase_whiteboard", "wipe_vase"}
    assert not {r.seed for r in train} & {r.seed for r in held}
    assert all(is_heldout(s, 10) for s in (9, 19, 1009)) and not is_heldout(90, 10)
    every = select_episodes(tmp_path, "all", dataclasses.replace(CFG, successful_only=False))
    assert len(every) == 10
    with pytest.raises(ValueError, match="vocabulary"):
        select_episodes(tmp_path, "train", CFG, tasks=("fold_laundry",))


def test_window_config_refuses_strides_that_miss_the_cached_latent_frames():
    with pytest.raises(ValueError, match="multiples of latent_stride"):
        dataclasses.replace(CFG, future_stride=14, latent_stride=3).validate()
    with pytest.raises(ValueError, match="action_repr"):
        dataclasses.replace(CFG, action_repr="joint").validate()


#################################################################################
#                                Normalisation                                  #
#################################################################################

def test_normalised_data_has_zero_mean_unit_std_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.normal([1.0, -3.0, 100.0], [0.5, 2.0, 10.0], size=(5000, 3))
    n = Normalizer({"action": Stats.of(x)})
    z = n.normalize("action", x)
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-9)
    n.save(tmp_path)
    m = Normalizer.load(tmp_path)
    np.testing.assert_allclose(m.unnormalize("action", m.normalize("action", x)), x, atol=1e-9)
    s = m.stats["action"]
    assert s.count == 5000 and np.all(s.q01 < s.mean) and np.all(s.mean < s.q99)


def test_quantile_mode_maps_q01_q99_to_minus_one_one_and_constant_dims_are_only_centred():
    x = np.stack([np.linspace(0, 10, 1001), np.full(1001, 7.0)], 1)
    n = Normalizer({"w": Stats.of(x)}, mode="quantile")
    s = n.stats["w"]
    np.testing.assert_allclose(n.normalize("w", np.array([s.q01[0], 7.0]))[0], -1)
    np.testing.assert_allclose(n.normalize("w", np.array([s.q99[0], 7.0]))[0], 1)
    np.testing.assert_allclose(n.normalize("w", np.array([5.0, 8.0]))[1], 1.0)   # std 0: not blown up
    with pytest.raises(KeyError, match="no normalisation statistics"):
        n.normalize("proprio", x)
    with pytest.raises(ValueError, match="NaN"):
        Stats.of(np.array([[np.nan]]))


def test_normalizer_works_on_torch_tensors_like_numpy():
    import torch

    x = np.random.default_rng(1).normal(size=(50, 4))
    n = Normalizer({"a": Stats.of(x)})
    np.testing.assert_allclose(n.normalize("a", torch.tensor(x)).numpy(), n.normalize("a", x), atol=1e-12)


#################################################################################
#                                 Latent cache                                  #
#################################################################################

def test_latent_cache_encodes_once_and_recomputes_stale_episodes(tmp_path):
    paths = write_synthetic_store(tmp_path / "store", seeds=(0, 1), frames=10)
    calls = []

    def encode(images):
        calls.append(len(images["wrist"]))
        T = len(images["wrist"])
        return np.stack([np.stack([img.mean((1, 2, 3)) for img in images.values()], 1)] * 2, -1)[
            ..., None, None, :].repeat(2, -2).reshape(T, 3, 1, 2, 2)

    cache = LatentCache(tmp_path / "lat", "abc123", ("wrist", "front", "top"), frame_stride=3)
    out = cache.ensure(paths, encode)
    assert calls == [4, 4] and out[paths[0]].shape == (4, 3, 1, 2, 2)    # frames 0, 3, 6, 9
    cache.ensure(paths, encode)
    assert calls == [4, 4]                                              # cached: nothing encoded
    # Re-collecting an episode (new images) makes its latents stale.
    write_episode(tmp_path / "store", synthetic_episode("erase_whiteboard", 0, 5, frames=10), fsync=False,
                  overwrite=True)
    assert cache.get(paths[0]) is None
    cache.ensure(paths, encode)
    assert calls == [4, 4, 4]
    # Another autoencoder checkpoint never reads these latents.
    assert LatentCache(tmp_path / "lat", "other", ("wrist", "front", "top"), 3).get(paths[1]) is None


def test_instruction_tokens_are_stable_hashed_words_with_zero_padding():
    a = tokenize_instruction("Erase the ink from the whiteboard", 1024, 8)
    b = tokenize_instruction("erase the ink, from the whiteboard!", 1024, 8)
    assert a.tolist() == b.tolist() and a[6:].tolist() == [0, 0] and np.all(a[:6] > 0)
    assert a[1] == a[4]                                                 # "the" twice, one id
    with pytest.raises(ValueError):
        tokenize_instruction("  ", 1024)


def _episode(frames=40):
    import tempfile

    d = tempfile.mkdtemp()
    return load_episode(write_episode(d, synthetic_episode("erase_whiteboard", 0, 0, frames), fsync=False))
