"""`fawam demo`, end to end on a cut-down budget: the expert episode, then a FAWAM trained inside
the demo closing the loop through the runtime, with its video; a rerun resumes."""

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file

import fawam.demo as demo
from fawam.cli import main


def _two_steps(monkeypatch):
    """The demo preset with 2 steps per stage: the machinery, not the skill."""
    import dataclasses

    from fawam import presets

    tp = presets.TRAIN_PRESETS[demo.DEMO_PRESET]
    cut = {st: dataclasses.replace(tp.stage(st), steps=2, ckpt_every=2, warmup_steps=1) for st in presets.STAGES}
    monkeypatch.setitem(presets.TRAIN_PRESETS, demo.DEMO_PRESET, dataclasses.replace(tp, **cut))


def test_the_demo_trains_fawam_and_closes_the_loop_with_a_video(tmp_path, monkeypatch):
    _two_steps(monkeypatch)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--demos", "10", "--trials", "1", "--no-progress"]) == 0
    s = json.loads((out / "demo_summary.json").read_text())
    assert s["expert"]["success"] and (out / "erase_whiteboard.mp4").stat().st_size > 0
    f = s["fawam"]
    assert f["demonstrations"] == 10 and f["steps"] == {"ae": 2, "video": 2, "action": 2}
    info = json.loads((out / "fawam_eval" / "eval_info.json").read_text())
    assert info["command"]["policy"] == str(out / "runs" / "action" / "final") and len(info["episodes"]) == 1
    assert info["episodes"][0]["seed"] >= 1_000_000 and info["episodes"][0]["chunks"]["applied"] >= 1
    assert f["video"] and Path(f["video"]).stat().st_size > 0    # views, measured vs predicted wrench, gate
    # a rerun finds every step finished: nothing is collected, trained or run again
    weights = {p: load_file(p) for p in (out / "runs").rglob("final/model.safetensors")}
    assert len(weights) == 3
    assert main(["demo", "--out", str(out), "--demos", "10", "--trials", "1", "--no-progress"]) == 0
    for p, w in weights.items():
        again_w = load_file(p)
        assert set(again_w) == set(w) and all(np.array_equal(again_w[k], w[k]) for k in w)
    again = json.loads((out / "fawam_eval" / "eval_info.json").read_text())
    assert again["episodes"][0]["wall_s"] == info["episodes"][0]["wall_s"]     # the episode was not rerun


def test_no_fawam_runs_the_expert_only(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--no-fawam"]) == 0
    s = json.loads((out / "demo_summary.json").read_text())
    assert "fawam" not in s and s["expert"]["success"] and not (out / "runs").exists()
