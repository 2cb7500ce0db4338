"""Collection writes complete multi-rate episodes and survives being killed."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fawam.collect.demos import collect
from fawam.data import EpisodeStore, load_episode

TASK = "erase_whiteboard"
SMALL = ["--image-width", "32", "--image-height", "24"]


def test_small_collection_writes_complete_multirate_episodes(tmp_path):
    summary = collect(TASK, 2, tmp_path, workers=1, image_width=32, image_height=24, progress=False)
    assert summary["complete"] == 2 and summary["collected"] == 2 and not summary["errors"]
    store = EpisodeStore(tmp_path)
    eps = list(store)
    assert [e.index for e in eps] == [0, 1] and [e.meta["seed"] for e in eps] == [0, 1]
    assert summary["successes"] == sum(e.success for e in eps)
    for ep in eps:
        m, fr, wr = ep.meta, ep.frames, ep.wrench
        T, N = len(fr["t_s"]), len(wr["t_s"])
        # 30 Hz frames from t = 0, 120 Hz wrench: four samples per frame, the last step possibly cut short.
        np.testing.assert_allclose(np.diff(fr["t_s"]), 1 / 30, atol=1e-6)
        np.testing.assert_allclose(np.diff(wr["t_s"]), 1 / 120, atol=1e-6)
        assert fr["t_s"][0] == 0.0 and wr["t_s"][0] == pytest.approx(1 / 120)
        assert 4 * T - 3 <= N <= 4 * T
        assert wr["t_s"][-1] == pytest.approx(m["duration_s"])
        for cam in ("wrist", "front", "top"):
            assert fr[f"image.{cam}"].shape == (T, 24, 32, 3) and fr[f"image.{cam}"].dtype == np.uint8
        assert fr["proprio"].shape == (T, 12) and fr["action"].shape == (T, 6)
        assert wr["raw"].shape == wr["filtered"].shape == (N, 6) and wr["contact_force_n"].shape == (N,)
        for key in ("task", "instruction", "variation", "perturbation", "seed", "expert_mode", "success",
                    "failure_reason", "duration_s", "rates_hz", "cameras", "image_size", "sim_config",
                    "provenance", "created_utc", "schema_version"):
            assert key in m, key
        assert m["rates_hz"] == {"wrench": 120.0, "frames": 30.0} and m["sim_config"]["image_width"] == 32
        assert set(m["variation"]) == {"inclination_rad", "height_m"} and m["perturbation"] is None
    # Running it again skips what is there.
    again = collect(TASK, 2, tmp_path, workers=1, image_width=32, image_height=24, progress=False)
    assert again["collected"] == 0 and again["skipped"] == 2
    with pytest.raises(ValueError, match="collected with"):
        collect(TASK, 2, tmp_path, workers=1, image_width=40, image_height=24, progress=False)


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_killed_collection_resumes_without_duplicates_or_half_episodes(tmp_path):
    cmd = [sys.executable, "-m", "fawam", "collect", "--task", TASK, "--episodes", "3", "--root", str(tmp_path),
           "--workers", "1", "--no-progress", *SMALL]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    task_dir = tmp_path / TASK
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline and proc.poll() is None:
        workers = workers or _children(proc.pid)
        if task_dir.is_dir() and any(p.name.startswith("episode_") for p in task_dir.iterdir()):
            break
        time.sleep(0.05)
    assert proc.poll() is None, "collection finished before it could be killed: " + proc.stderr.read().decode()
    workers = workers or _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    time.sleep(0.5)
    assert workers and not any(_alive(w) for w in workers), "workers outlived their killed collector"

    store = EpisodeStore(tmp_path)
    first = store.completed_indices(TASK)
    assert first and first < {0, 1, 2}
    assert not store.verify(TASK)  # whatever is visible is whole

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert rerun.returncode == 0, rerun.stderr
    assert store.completed_indices(TASK) == {0, 1, 2}
    names = sorted(p.name for p in task_dir.iterdir())
    assert names == ["episode_000000", "episode_000001", "episode_000002"]  # no duplicates, no temp dirs left
    eps = [load_episode(p, images=False) for p in store.episodes(TASK)]
    assert [e.meta["seed"] for e in eps] == [0, 1, 2]
    assert f"{len(first)} skipped" in rerun.stdout


def test_dart_noise_moves_the_executed_pose_and_keeps_the_expert_command_as_the_label(tmp_path):
    root = tmp_path / "demos"
    collect("erase_whiteboard", 1, root, workers=1, progress=False, image_width=32, image_height=24,
            action_noise_m=0.005)
    ep = load_episode(root / "erase_whiteboard" / "episode_000000", images=False)
    label, executed = ep.streams["frames"]["action"], ep.streams["frames"]["executed_action"]
    offset = executed[:, :3] - label[:, :3]
    assert ep.meta["action_noise_m"] == ep.meta["action_noise_std_m"] == 0.005   # Erase: scale 1
    assert 0.002 < offset.std() < 0.008 and np.allclose(executed[:, 3:], label[:, 3:])
    with pytest.raises(ValueError, match="collected with"):   # no mixing settings under one root
        collect("erase_whiteboard", 1, root, workers=1, progress=False, image_width=32, image_height=24,
                action_noise_m=0.003)


def test_pivot_demonstrations_record_the_experts_plan_and_an_earlier_plans_are_not_mixed_in(tmp_path):
    import json

    from fawam.data.store import META_DIGEST_KEY, meta_digest

    root = tmp_path / "demos"
    collect("pivot_box", 1, root, workers=1, progress=False, image_width=32, image_height=24)
    path = root / "pivot_box" / "episode_000000"
    meta = json.loads((path / "meta.json").read_text())
    assert meta["expert_plan"] == "table_touch"
    del meta["expert_plan"], meta[META_DIGEST_KEY]      # an episode of the first plan (the box-top touch)
    (path / "meta.json").write_text(json.dumps({**meta, META_DIGEST_KEY: meta_digest(meta)}))
    with pytest.raises(ValueError, match="expert_plan"):
        collect("pivot_box", 2, root, workers=1, progress=False, image_width=32, image_height=24)
