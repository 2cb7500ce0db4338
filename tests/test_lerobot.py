"""LeRobot v3.0 interop (fawam.data.lerobot_*): the exported tree file by file, the round trip
store -> dataset -> store stream for stream, the wrench window rebuilt from the 30 Hz rows, a
dataset with a single frame-rate force feature, and LeRobot's own LeRobotDataset reading the export
(skipped where LeRobot is not installed: `pip install -e ".[lerobot]"`)."""

import json
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

from fawam.cli import main  # noqa: E402
from fawam.data.lerobot_format import feature_stats  # noqa: E402
from fawam.data.store import EpisodeStore, load_episode  # noqa: E402
from fawam.data.windows import EpisodeTimeline  # noqa: E402
from fawam.signal import WrenchFilter  # noqa: E402
from synthetic_store import write_synthetic_store  # noqa: E402

TASKS = ("erase_whiteboard", "wipe_vase")
CAMS = ("wrist", "front", "top")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lerobot")
    write_synthetic_store(tmp / "store", tasks=TASKS, seeds=(0, 1, 9), frames=40)
    assert main(["export-lerobot", "--store", str(tmp / "store"), "--out", str(tmp / "ds")]) == 0
    assert main(["import-lerobot", str(tmp / "ds"), "--out", str(tmp / "back")]) == 0
    assert main(["export-lerobot", "--store", str(tmp / "store"), "--out", str(tmp / "split"),   # a file per episode
                 "--data-files-size-mb", "0", "--video-files-size-mb", "0"]) == 0
    return tmp


def test_the_export_follows_the_v3_layout_file_by_file(exported):
    ds = exported / "ds"
    files = sorted(str(p.relative_to(ds)) for p in ds.rglob("*") if p.is_file())
    assert files == sorted(["README.md", "meta/info.json", "meta/stats.json", "meta/tasks.parquet",
                            "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet",
                            *[f"videos/observation.images.{c}/chunk-000/file-000.mp4" for c in CAMS]])
    info = json.loads((ds / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert info["total_episodes"] == 6 and info["total_frames"] == 240 and info["total_tasks"] == 2
    assert info["splits"] == {"train": "0:6"} and info["chunks_size"] == 1000
    assert info["data_files_size_in_mb"] == 100 and info["video_files_size_in_mb"] == 200
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    assert all({"dtype", "shape", "names"} <= set(v) for v in f.values())
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[key]["shape"] == [1]
    assert f["timestamp"]["dtype"] == "float32" and f["index"]["dtype"] == "int64"
    assert f["observation.state"] == {"dtype": "float32", "shape": [12], "names": [
        "x", "y", "z", "rx", "ry", "rz", "vx", "vy", "vz", "vrx", "vry", "vrz"]}
    assert f["action"] == {"dtype": "float64", "shape": [6], "names": ["x", "y", "z", "rx", "ry", "rz"]}
    assert f["observation.wrench"]["shape"] == [4, 6] and f["observation.wrench"]["dtype"] == "float64"
    assert f["observation.wrench"]["names"]["axes"] == ["fx", "fy", "fz", "tx", "ty", "tz"]
    assert f["observation.wrench_raw"]["shape"] == [4, 6] and f["fawam.wrench.t_s"]["shape"] == [4]
    assert f["fawam.wrench.count"]["shape"] == [1] and f["fawam.t_s"]["dtype"] == "float64"
    assert {k for k in f if k.startswith("observation.")} == {"observation.state", "observation.wrench", "observation.wrench_raw", *[f"observation.images.{c}" for c in CAMS]}
    for c in CAMS:
        v = f[f"observation.images.{c}"]
        assert v["dtype"] == "video" and v["shape"] == [96, 128, 3] and v["names"] == ["height", "width", "channels"]
        assert v["info"]["video.codec"] == "h264" and v["info"]["video.fps"] == 30
    stats = json.loads((ds / "meta/stats.json").read_text())
    assert set(stats) == set(f)
    assert all(set(s) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"} for s in stats.values())
    assert np.shape(stats["observation.images.wrist"]["mean"]) == (3, 1, 1)
    assert np.shape(stats["observation.wrench"]["mean"]) == (6,) and stats["action"]["count"] == [240]
    tasks = pq.read_table(ds / "meta/tasks.parquet").to_pandas() if _has_pandas() else None
    if tasks is not None:                                    # pandas restores LeRobot's instruction index
        assert list(tasks.index) == ["erase the ink from the whiteboard", "wipe the dirt off the vase"]
    eps = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == list(range(6)) and [e["length"] for e in eps] == [40] * 6
    assert [e["dataset_from_index"] for e in eps] == list(range(0, 240, 40))
    assert [e["videos/observation.images.top/from_timestamp"] for e in eps] == pytest.approx(np.arange(6) * 40 / 30)
    assert [(e["fawam/task"], e["seed"], e["success"]) for e in eps] == [(t, s, True) for t in TASKS for s in (0, 1, 9)]
    assert all("stats/observation.state/mean" in e and json.loads(e["variation"]) == {} for e in eps)


def _has_pandas():
    import importlib.util

    return importlib.util.find_spec("pandas") is not None


def test_the_round_trip_gives_back_every_stream_exactly(exported):
    a, b = EpisodeStore(exported / "store"), EpisodeStore(exported / "back")
    assert [p.relative_to(a.root) for p in a.episodes()] == [p.relative_to(b.root) for p in b.episodes()]
    for pa_, pb in zip(a.episodes(), b.episodes()):
        ea, eb = load_episode(pa_), load_episode(pb)
        assert {g: list(s) for g, s in ea.streams.items()} == {g: list(s) for g, s in eb.streams.items()}
        for g, streams in ea.streams.items():
            for name, x in streams.items():
                y = eb.streams[g][name]
                assert x.dtype == y.dtype and x.shape == y.shape, (g, name)
                assert np.array_equal(x, y), (g, name, np.abs(x.astype(float) - y).max())  # images too: lossless
        skip = {"created_utc", "meta_sha256", "files", "imported_from"}
        assert {k: v for k, v in ea.meta.items() if k not in skip} == {k: v for k, v in eb.meta.items() if k not in skip}


def test_the_lossy_codec_keeps_every_number_and_images_within_its_loss(exported, tmp_path):
    assert main(["export-lerobot", "--store", str(exported / "store"), "--out", str(tmp_path / "ds"),
                 "--video-codec", "libx264"]) == 0
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["features"]["observation.images.top"]["info"]["video.pix_fmt"] == "yuv420p"
    assert "lossy" in (tmp_path / "ds/README.md").read_text()
    mb = {d: sum(p.stat().st_size for p in (d / "videos").rglob("*.mp4")) for d in (tmp_path / "ds", exported / "ds")}
    assert mb[tmp_path / "ds"] < mb[exported / "ds"]
    assert main(["import-lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "back")]) == 0
    for pa_, pb in zip(EpisodeStore(exported / "store").episodes(), EpisodeStore(tmp_path / "back").episodes()):
        ea, eb = load_episode(pa_), load_episode(pb)
        assert all(np.array_equal(x, eb.wrench[n]) for n, x in ea.wrench.items())
        for name, x in ea.frames.items():
            if name.startswith("image."):
                err = np.abs(x.astype(int) - eb.frames[name])
                assert x.shape == eb.frames[name].shape and err.mean() < 3.0, (name, err.mean())  # measured 1.2
            else:
                assert np.array_equal(x, eb.frames[name]), name


def test_the_60_sample_window_is_the_last_15_frame_rows(exported):
    """What a LeRobot user rebuilds from the frame rows is what fawam's windows hold."""
    data = pq.read_table(exported / "ds/data/chunk-000/file-000.parquet")
    ep_index = data.column("episode_index").to_numpy()
    blocks = np.asarray(data.column("observation.wrench").to_pylist())          # [N, 4, 6]
    for e, path in enumerate(EpisodeStore(exported / "store").episodes()):
        tl = EpisodeTimeline.from_episode(load_episode(path, images=False))
        rows = blocks[ep_index == e]
        padded = np.concatenate([np.zeros((14, 4, 6)), rows])
        for k in range(len(rows)):
            assert np.array_equal(padded[k:k + 15].reshape(60, 6), tl.wrench_window(k)), (e, k)


def test_a_recorded_rollout_round_trips_and_its_rows_hold_what_the_env_observed(tmp_path):
    """40 steps of the Erase Whiteboard expert (no cameras): the [4, 6] blocks of frames k-14..k are
    the env's own obs["wrench"] at frame k, the card's taring and filtering rule reproduces the
    filtered stream from the raw one, and the store comes back exactly (meta with sim config too)."""
    from scipy import signal as sps

    from fawam.data.recorder import Recorder
    from fawam.data.store import write_episode
    from fawam.signal import butterworth_sos
    from fawam.sim import make_env, make_expert

    env = make_env("erase_whiteboard", render=False)
    expert = make_expert("erase_whiteboard", env, seed=3)
    rec = Recorder(env, seed=3)
    obs, info = env.reset(seed=3)
    expert.reset(obs, info)
    rec(None, None, info)
    seen = []
    for _ in range(40):
        action = expert.act(obs)
        seen.append(obs["wrench"].copy())
        obs_next, _, _, _, info = env.step(action)
        rec(obs, action, info)
        obs = obs_next
    env.close()
    write_episode(tmp_path / "store", rec.episode(), fsync=False)
    assert main(["export-lerobot", "--store", str(tmp_path / "store"), "--out", str(tmp_path / "ds")]) == 0
    data = pq.read_table(tmp_path / "ds/data/chunk-000/file-000.parquet")
    blocks = np.concatenate([np.zeros((14, 4, 6)), np.asarray(data.column("observation.wrench").to_pylist())])
    for k in range(40):
        np.testing.assert_array_equal(blocks[k:k + 15].reshape(60, 6).astype(np.float32), seen[k])
    assert data.column("fawam.wrench.count").to_pylist() == [0] + [4] * 39
    ep = load_episode(EpisodeStore(tmp_path / "store").episodes()[0])
    tared = ep.wrench["raw"] - np.asarray(ep.meta["wrench_tare_offset"])
    np.testing.assert_allclose(sps.sosfilt(butterworth_sos(), tared, axis=0), ep.wrench["filtered"], atol=1e-12)
    card = (tmp_path / "ds/README.md").read_text()
    assert "environment applies to the tool" in card and "Butterworth" in card and "N m" in card
    assert main(["import-lerobot", str(tmp_path / "ds"), "--out", str(tmp_path / "back")]) == 0
    back = load_episode(EpisodeStore(tmp_path / "back").episodes()[0])
    for g in ep.streams:
        assert list(ep.streams[g]) == list(back.streams[g])
        for name, x in ep.streams[g].items():
            assert x.dtype == back.streams[g][name].dtype and np.array_equal(x, back.streams[g][name]), (g, name)
    skip = {"created_utc", "meta_sha256", "files", "imported_from"}
    assert {k: v for k, v in ep.meta.items() if k not in skip} == {k: v for k, v in back.meta.items() if k not in skip}


def test_stats_are_lerobots_per_feature_statistics(exported):
    data = pq.read_table(exported / "ds/data/chunk-000/file-000.parquet")
    stats = json.loads((exported / "ds/meta/stats.json").read_text())
    state = np.asarray(data.column("observation.state").to_pylist())
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-6, atol=1e-9)
    assert stats["observation.state"]["min"] == pytest.approx(state.min(0).tolist())
    s = feature_stats(np.zeros((5, 4, 6)))
    assert s["mean"].shape == (6,) and s["count"].tolist() == [5]
    img = np.random.default_rng(0).integers(0, 256, (7, 9, 11, 3)).astype(np.uint8)
    s, px = feature_stats(img, image=True), img.reshape(-1, 3) / 255.0      # from histograms, exactly
    for key, ref in {"min": px.min(0), "max": px.max(0), "mean": px.mean(0), "std": px.std(0),
                     "q01": np.quantile(px, 0.01, axis=0), "q50": np.quantile(px, 0.5, axis=0),
                     "q99": np.quantile(px, 0.99, axis=0)}.items():
        np.testing.assert_allclose(s[key].reshape(3), ref, atol=1e-12, err_msg=key)


def test_a_single_frame_rate_force_feature_is_held_to_120_hz_and_filtered(exported, tmp_path):
    ds = _foreign_copy(exported / "ds", tmp_path / "foreign")
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "st"), "--wrench-key", "observation.force"]) == 2
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "st"), "--wrench-key", "observation.force",
                 "--task", "wipe_vase", "--image-keys", "observation.images.wrist", "observation.images.front=front",
                 "observation.images.top"]) == 0
    force = np.asarray(pq.read_table(ds / "data/chunk-000/file-000.parquet").column("observation.force").to_pylist())
    eps = EpisodeStore(tmp_path / "st").episodes("wipe_vase")
    assert len(eps) == 6
    ep = load_episode(eps[1])
    f = force[40:80]
    np.testing.assert_array_equal(ep.wrench["raw"], np.repeat(f, 4, axis=0))
    np.testing.assert_allclose(ep.wrench["t_s"], (np.arange(40)[:, None] / 30 + np.arange(4) / 120).reshape(-1), atol=1e-6)
    np.testing.assert_array_equal(ep.wrench["filtered"], WrenchFilter()(np.repeat(f, 4, axis=0)))
    tl = EpisodeTimeline.from_episode(ep)
    assert np.array_equal(tl.wrench_window(10)[-1], ep.wrench["filtered"][40])     # frame 10 sees its own reading
    assert ep.meta["wrench_import"]["key"] == "observation.force" and ep.rate_hz("wrench") == 120.0
    assert sorted(ep.images()) == sorted(CAMS)


def test_image_keys_import_every_mapping_and_refuse_a_camera_named_twice(exported, tmp_path, capsys):
    """One video may fill several cameras (a one-camera dataset for a three-camera preset); two
    videos may not fill one camera."""
    ds, wrist = exported / "ds", "observation.images.wrist"
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "st"), "--image-keys", f"{wrist}=wrist",
                 "--image-keys", f"{wrist}=front", f"{wrist}=top"]) == 0
    src, ep = load_episode(EpisodeStore(exported / "store").episodes()[0]), load_episode(EpisodeStore(tmp_path / "st").episodes()[0])
    assert sorted(ep.images()) == sorted(CAMS)
    assert all(np.array_equal(img, src.images()["wrist"]) for img in ep.images().values())
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "x"), "--image-keys", f"{wrist}=wrist",
                 "observation.images.top=wrist"]) == 2
    err = capsys.readouterr().err
    assert "camera 'wrist' twice" in err and "observation.images.top" in err
    assert not (tmp_path / "x").exists()


def test_re_importing_a_foreign_dataset_is_refused_and_the_store_keeps_its_episodes(exported, tmp_path, capsys):
    ds = _foreign_copy(exported / "ds", tmp_path / "foreign")
    argv = ["import-lerobot", str(ds), "--out", str(tmp_path / "st"), "--wrench-key", "observation.force",
            "--task", "wipe_vase", "--image-keys", "observation.images.wrist"]
    assert main(argv) == 0
    capsys.readouterr()
    before = sorted(p.name for p in EpisodeStore(tmp_path / "st").episodes())
    assert len(before) == 6
    assert main(argv) == 2                                       # the same dataset again: nothing appended
    err = capsys.readouterr().err
    assert "already holds episodes [0, 1, 2, 3, 4, 5]" in err and str(ds.resolve()) in err
    assert sorted(p.name for p in EpisodeStore(tmp_path / "st").episodes()) == before
    assert main([*argv, "--task", "erase_whiteboard"]) == 2      # under another task neither


def test_a_dataset_of_another_image_size_is_refused_before_stage_ae_naming_both_sizes(tmp_path, capsys):
    """64 x 80 images import (a store holds any size) but the tiny preset's models read 96 x 128:
    every stage says so before training, instead of stage video failing in its patchify."""
    from fawam.data.store import write_episode
    from synthetic_store import synthetic_episode

    for i, seed in enumerate((0, 9)):
        write_episode(tmp_path / "small", synthetic_episode("wipe_vase", i, seed, frames=12, hw=(64, 80)), fsync=False)
    assert main(["export-lerobot", "--store", str(tmp_path / "small"), "--out", str(tmp_path / "ds")]) == 0
    ds = _foreign_copy(tmp_path / "ds", tmp_path / "foreign")
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "st"), "--wrench-key", "observation.force",
                 "--task", "wipe_vase"]) == 0
    capsys.readouterr()
    for stage in ("ae", "video"):
        assert main(["train", "--stage", stage, "--preset", "tiny", "--data", str(tmp_path / "st"),
                     "--out", str(tmp_path / "runs"), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "64x80" in err and "preset 'tiny'" in err and "96x128" in err and "128x96" in err, err
        assert "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "runs").exists()


def _foreign_copy(src: Path, dst: Path) -> Path:
    """A dataset as another recorder would write it: one [6] force per frame, no fawam columns."""
    import shutil

    shutil.copytree(src, dst)
    data_path = dst / "data/chunk-000/file-000.parquet"
    data = pq.read_table(data_path)
    force = np.asarray(data.column("observation.wrench").to_pylist())[:, -1, :]
    keep = [c for c in data.column_names if not c.startswith(("observation.wrench", "fawam."))]
    data = data.select(keep).append_column("observation.force", pa.FixedSizeListArray.from_arrays(
        pa.array(force.reshape(-1).astype(np.float32)), 6))
    pq.write_table(data, data_path)
    ep_path = dst / "meta/episodes/chunk-000/file-000.parquet"
    eps = pq.read_table(ep_path)
    pq.write_table(eps.select([c for c in eps.column_names if not c.startswith("fawam") and c not in ("seed",)]), ep_path)
    info = json.loads((dst / "meta/info.json").read_text())
    info["features"] = {k: v for k, v in info["features"].items() if k in keep or v["dtype"] == "video"}
    info["features"]["observation.force"] = {"dtype": "float32", "shape": [6], "names": ["fx", "fy", "fz", "tx", "ty", "tz"]}
    (dst / "meta/info.json").write_text(json.dumps(info))
    return dst


def test_the_commands_refuse_what_they_cannot_do_faithfully(exported, tmp_path, capsys):
    assert main(["export-lerobot", "--store", str(exported / "store"), "--out", str(exported / "ds")]) == 2
    assert "does not exist yet" in capsys.readouterr().err
    assert main(["import-lerobot", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a LeRobot dataset" in capsys.readouterr().err
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 30, "features": {}}))
    assert main(["import-lerobot", str(old), "--out", str(tmp_path / "x")]) == 2
    assert "v2.1" in capsys.readouterr().err
    assert main(["import-lerobot", str(exported / "ds"), "--out", str(tmp_path / "x"), "--wrench-key", "nope"]) == 2
    assert "no feature 'nope'" in capsys.readouterr().err
    assert main(["import-lerobot", str(exported / "ds"), "--out", str(tmp_path / "x"),
                 "--state-key", "observation.state", "action"]) == 2
    assert "gives 18 values" in capsys.readouterr().err
    assert main(["import-lerobot", str(exported / "ds"), "--out", str(tmp_path / "x"), "--task", "fold_laundry"]) == 2
    assert "not one of fawam's tasks" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()                        # refused before anything was written


@pytest.mark.parametrize("name", ["ds", "split"])
def test_lerobots_own_dataset_class_loads_the_export(exported, name):
    """LeRobot's LeRobotDataset from the local directory (no hub): every frame's state, action, wrench
    block (LeRobot hands out float32 tensors) and decoded images match the store."""
    lerobot = pytest.importorskip("ledataset.datasets.lerobot_dataset", reason="LeRobot (lerobot-dataset) not installed")
    ds = lerobot.LeRobotDataset("local/fawam", root=exported / name)
    assert len(ds) == 240 and ds.meta.total_episodes == 6
    for e, path in enumerate(EpisodeStore(exported / "store").episodes()):
        ep = load_episode(path)
        tl = EpisodeTimeline.from_episode(ep)
        for k in (0, 1, 17, 39):
            item = ds[e * 40 + k]
            assert item["task"] == ep.meta["instruction"] and int(item["frame_index"]) == k
            np.testing.assert_array_equal(item["observation.state"].numpy(), ep.frames["proprio"][k])
            np.testing.assert_array_equal(item["action"].numpy(), ep.frames["action"][k].astype(np.float32))
            np.testing.assert_array_equal(item["observation.wrench"].numpy(),
                                          tl.wrench_window(k)[-4:].astype(np.float32))
            for cam, frames in ep.images().items():
                img = (item[f"observation.images.{cam}"].numpy().transpose(1, 2, 0) * 255).round()
                assert np.abs(img - frames[k]).max() == 0, (e, k, cam)


def test_size_limits_spread_rows_and_videos_over_files_that_read_back(exported, tmp_path):
    ds = exported / "split"
    assert sorted(p.name for p in (ds / "data/chunk-000").iterdir()) == [f"file-{i:03d}.parquet" for i in range(6)]
    assert sorted(p.name for p in (ds / "videos/observation.images.top/chunk-000").iterdir()) == \
        [f"file-{i:03d}.mp4" for i in range(6)]
    eps = pq.read_table(ds / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["data/file_index"] for e in eps] == list(range(6))
    assert all(e["videos/observation.images.wrist/from_timestamp"] == 0 for e in eps)
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "back")]) == 0
    for pa_, pb in zip(EpisodeStore(exported / "store").episodes(), EpisodeStore(tmp_path / "back").episodes()):
        ea, eb = load_episode(pa_), load_episode(pb)
        assert all(np.array_equal(x, eb.streams[g][n]) for g, s in ea.streams.items() for n, x in s.items())
    assert main(["import-lerobot", str(ds), "--out", str(tmp_path / "back")]) == 2     # already there: refused


def test_a_dataset_written_by_lerobot_itself_imports(tmp_path):
    """LeRobot's own writer (h264, yuv420p: lossy) with a [6] force per frame: numbers exact, held to
    120 Hz; pixels within the codec's loss (chroma subsampling blurs the coloured square's edges)."""
    lerobot = pytest.importorskip("ledataset.datasets.lerobot_dataset", reason="LeRobot (lerobot-dataset) not installed")
    feats = {"observation.state": {"dtype": "float32", "shape": (12,), "names": None},
             "observation.force": {"dtype": "float32", "shape": (6,), "names": None},
             "action": {"dtype": "float32", "shape": (6,), "names": None},
             "observation.images.wrist": {"dtype": "video", "shape": (96, 128, 3), "names": ["height", "width", "channels"]}}
    ds = lerobot.LeRobotDataset.create("local/v", fps=30, features=feats, root=tmp_path / "lr", vcodec="h264")
    rng = np.random.default_rng(0)
    written = []
    for _ in range(2):
        for k in range(20):
            img = np.full((96, 128, 3), 60, np.uint8)
            img[30:50, 4 * k:4 * k + 16] = (250, 200, 30)
            frame = {"observation.state": rng.standard_normal(12).astype(np.float32),
                     "observation.force": rng.standard_normal(6).astype(np.float32),
                     "action": rng.standard_normal(6).astype(np.float32), "observation.images.wrist": img}
            written.append(frame)
            ds.add_frame({**frame, "task": "wipe the vase"})
        ds.save_episode()
    ds.finalize()
    assert main(["import-lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "st"),
                 "--wrench-key", "observation.force", "--task", "wipe_vase"]) == 0
    for e, path in enumerate(EpisodeStore(tmp_path / "st").episodes("wipe_vase")):
        ep, ref = load_episode(path), written[20 * e:20 * e + 20]
        assert ep.meta["instruction"] == "wipe the vase" and ep.meta["seed"] == e
        np.testing.assert_array_equal(ep.frames["proprio"], [f["observation.state"] for f in ref])
        np.testing.assert_array_equal(ep.frames["action"], [f["action"] for f in ref])
        np.testing.assert_array_equal(ep.wrench["raw"], np.repeat([f["observation.force"] for f in ref], 4, axis=0))
        err = np.abs(ep.images()["wrist"].astype(int) - [f["observation.images.wrist"] for f in ref])
        assert err.mean() < 1.0 and err.max() <= 80, (err.mean(), err.max())
