"""The episode store keeps every stream exactly, and never hands out a damaged or half episode."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

from fawam.data import (CorruptEpisodeWarning, EpisodeCorruptError, EpisodeExistsError, EpisodeStore,
                        Recorder, load_episode, write_episode)

TASK = "erase_whiteboard"


def synthetic_episode(index: int = 0, frames: int = 12, h: int = 13, w: int = 18, intervention: bool = False,
                      seed: int = 0) -> dict:
    """An episode shaped like a recorded one: 120 Hz wrench, 30 Hz frames with odd-sized images."""
    rng = np.random.default_rng(seed)
    n = 4 * frames - 2  # a terminal step that ended after 2 of its 4 wrench ticks
    t_w = np.arange(1, n + 1) / 120.0
    frames_group = {
        "t_s": np.arange(frames) / 30.0,
        "proprio": rng.normal(size=(frames, 12)).astype(np.float32),
        "action": rng.normal(size=(frames, 6)),
        "action_clipped": rng.random(frames) < 0.2,
        **{f"image.{c}": rng.integers(0, 256, (frames, h, w, 3), dtype=np.uint8) for c in ("wrist", "front", "top")},
    }
    if intervention:
        frames_group["base_action"] = rng.normal(size=(frames, 6))
        frames_group["corrected_action"] = rng.normal(size=(frames, 6))
        frames_group["gate"] = (rng.random(frames) < 0.5).astype(np.uint8)
    return {
        "meta": {"task": TASK, "episode_index": index, "seed": seed, "instruction": "erase the ink",
                 "variation": {"inclination_rad": 0.1}, "perturbation": None, "success": True,
                 "failure_reason": None},
        "rates_hz": {"wrench": 120.0, "frames": 30.0, **({"gate_10hz": 10.0} if intervention else {})},
        "streams": {
            "wrench": {"t_s": t_w, "raw": rng.normal(size=(n, 6)), "filtered": rng.normal(size=(n, 6)),
                       "contact_force_n": np.abs(rng.normal(size=n))},
            "frames": frames_group,
            **({"gate_10hz": {"t_s": np.arange(frames // 3) / 10.0,
                              "gate": rng.random(frames // 3).astype(np.float32)}} if intervention else {}),
        },
    }


def test_round_trip_keeps_every_stream_dtype_and_meta(tmp_path):
    ep = synthetic_episode(index=42, intervention=True)
    path = write_episode(tmp_path, ep)
    assert path == tmp_path / TASK / "episode_000042"
    back = load_episode(path)
    assert set(back.streams) == set(ep["streams"])
    for group, arrays in ep["streams"].items():
        assert set(back.streams[group]) == set(arrays)
        for name, arr in arrays.items():
            got = back.streams[group][name]
            assert got.dtype == arr.dtype, (group, name)
            np.testing.assert_array_equal(got, arr, err_msg=f"{group}/{name}")
    for k, v in ep["meta"].items():
        assert back.meta[k] == v
    assert back.meta["streams"]["wrench"]["rate_hz"] == 120.0 and back.meta["streams"]["frames"]["length"] == 12
    assert back.meta["schema_version"] == 2 and "fawam_version" in back.meta["provenance"]
    assert (path / "frames" / "image.wrist.mp4").is_file()  # images go to video, numbers to npy
    assert set(back.images()) == {"wrist", "front", "top"}
    no_img = load_episode(path, images=False)
    assert "image.top" not in no_img.frames and "action" in no_img.frames


def test_an_episode_is_never_overwritten(tmp_path):
    write_episode(tmp_path, synthetic_episode(index=1, seed=1))
    with pytest.raises(EpisodeExistsError):
        write_episode(tmp_path, synthetic_episode(index=1, seed=2))
    assert load_episode(tmp_path / TASK / "episode_000001").meta["seed"] == 1
    write_episode(tmp_path, synthetic_episode(index=1, seed=3), overwrite=True)  # only when asked
    assert load_episode(tmp_path / TASK / "episode_000001").meta["seed"] == 3
    assert EpisodeStore(tmp_path).temp_dirs() == []


def test_malformed_episodes_are_refused_before_writing(tmp_path):
    ep = synthetic_episode()
    ep["streams"]["frames"]["action"] = ep["streams"]["frames"]["action"][:-1]
    with pytest.raises(ValueError, match="frames/action"):
        write_episode(tmp_path, ep)
    ep = synthetic_episode()
    del ep["streams"]["wrench"]["t_s"]
    with pytest.raises(ValueError, match="t_s"):
        write_episode(tmp_path, ep)
    assert not (tmp_path / TASK).exists() or list((tmp_path / TASK).iterdir()) == []


@pytest.mark.parametrize("damage", ["truncate", "flip_byte"])
@pytest.mark.parametrize("rel", ["frames/action.npy", "frames/image.front.mp4"])
def test_damaged_file_is_named_and_skipped_by_iteration(tmp_path, damage, rel):
    for i in range(3):
        write_episode(tmp_path, synthetic_episode(index=i, seed=i))
    bad = tmp_path / TASK / "episode_000001"
    f = bad / rel
    data = bytearray(f.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 2] ^= 0x5A
    f.write_bytes(bytes(data))

    with pytest.raises(EpisodeCorruptError) as err:
        load_episode(bad)
    assert str(bad) in str(err.value) and rel in str(err.value)

    store = EpisodeStore(tmp_path)
    assert len(store) == 3  # listed (it is complete on disk) ...
    with pytest.warns(CorruptEpisodeWarning, match="episode_000001"):
        got = [ep.index for ep in store]
    assert got == [0, 2]  # ... but never read
    assert [p for p, _ in store.skipped] == [bad]
    assert [p for p, _ in store.verify()] == [bad]


def test_unreadable_meta_is_reported(tmp_path):
    for i in range(2):
        write_episode(tmp_path, synthetic_episode(index=i))
    (tmp_path / TASK / "episode_000000" / "meta.json").write_text('{"files": ')
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert [ep.index for ep in EpisodeStore(tmp_path)] == [1]
    assert any("episode_000000" in str(w.message) and "meta.json" in str(w.message) for w in caught)


def test_killed_writer_leaves_no_visible_episode(tmp_path):
    """A writer SIGKILLed at the worst moment (every file written, just before the rename)
    leaves only a hidden temp dir: not listed, not resumable-as-done, removed by clean_temp."""
    write_episode(tmp_path, synthetic_episode(index=0))
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_store import synthetic_episode
        from fawam.data import write_episode
        os.rename = lambda *a: os.kill(os.getpid(), signal.SIGKILL)
        write_episode({str(tmp_path)!r}, synthetic_episode(index=7))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    store = EpisodeStore(tmp_path)
    temps = store.temp_dirs(TASK)
    assert len(temps) == 1 and (temps[0] / "meta.json").is_file()  # complete data, but not under a real name
    assert [p.name for p in store.episodes()] == ["episode_000000"]
    assert store.completed_indices(TASK) == {0}
    assert len(list(store)) == 1
    assert store.clean_temp() == temps and store.temp_dirs() == []
    write_episode(tmp_path, synthetic_episode(index=7))  # the index is free to collect again
    assert store.completed_indices(TASK) == {0, 7}


def test_temp_dir_of_a_live_writer_is_kept(tmp_path):
    from fawam.data.store import _hostname

    host = _hostname()
    live = tmp_path / TASK / f".tmp-episode_000003-{host}-{os.getpid()}-abcd"
    live.mkdir(parents=True)
    store = EpisodeStore(tmp_path)
    assert store.clean_temp() == [] and live.exists()
    assert store.clean_temp(force=True) == [live]


def test_recorder_keeps_measured_wrench_samples_and_frame_times():
    """Frames carry the observation time; a terminal step's unfilled wrench slots are dropped."""
    rec = Recorder()
    info0 = {"t_s": 0.0, "variation": {"a": 1.0}, "perturbation": None, "progress": 0.0}
    rec(None, None, info0)
    steps = 3
    for k in range(steps):
        t = (4 * k + np.arange(1, 5)) / 120.0
        n_meas = 4 if k < steps - 1 else 2
        t_rec = np.where(np.arange(4) < n_meas, t, 0.0)
        info = {"t_s": float(t_rec[n_meas - 1]), "wrench_t_s": t_rec, "wrench_raw": np.ones((4, 6)) * k,
                "wrench_filtered": np.ones((4, 6)), "contact_force_n": np.full(4, 2.0), "progress": k / steps,
                "success": k == steps - 1, "failure_reason": None}
        obs = {"proprio": np.full(12, k, np.float32), "images": {"front": np.full((5, 6, 3), k, np.uint8)}}
        rec(obs, np.full(6, 0.1 * k), info)
    ep = rec.episode({"task": TASK, "episode_index": 0})
    fr, wr = ep["streams"]["frames"], ep["streams"]["wrench"]
    np.testing.assert_allclose(fr["t_s"], [0.0, 4 / 120, 8 / 120])
    np.testing.assert_allclose(wr["t_s"], np.arange(1, 11) / 120)
    assert fr["image.front"].shape == (3, 5, 6, 3) and fr["action"][2, 0] == pytest.approx(0.2)
    m = ep["meta"]
    assert m["success"] and m["num_frames"] == 3 and m["num_wrench"] == 10
    assert m["duration_s"] == pytest.approx(10 / 120) and m["cameras"] == ["front"]
    assert m["image_size"] == {"width": 6, "height": 5}
