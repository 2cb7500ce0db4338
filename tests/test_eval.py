"""`fawam eval`: closed-loop trials through the runtime on evaluation seeds, resumable, parallel,
with a success table whose intervals are Wilson's."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
from test_policy import make_policy, save_policy

from fawam.cli import main
from fawam.eval.config import EvalCommand, resolve_policy, runtime_config, with_suite_version
from fawam.eval.rollout import TaskRunner
from fawam.eval.run import run_eval
from fawam.eval.stats import wilson_interval
from fawam.eval.video import predicted_wrench
from fawam.policies.scripted import SCRIPTED_MODES
from fawam.presets import EVAL_FIRST_SEED
from fawam.suite import DEFAULT_SUITE_VERSION

# The privileged expert as a 1 Hz chunk policy on suite v0 (the floating tool): Peel Cucumber
# succeeds in ~6 s of simulated time, Pivot Box jams in ~2 s; neither renders, so an episode costs
# well under a second. What these tests state of evaluation records does not depend on the suite.
TASKS = ("peel_cucumber", "pivot_box")
TIMING = ("wall_s", "chunk_latency_s")   # wall-clock measurements: the only fields allowed to differ


def _cmd(out, **kw) -> EvalCommand:
    return EvalCommand(**{"policy": "scripted:privileged", "tasks": TASKS, "trials": 2, "out": str(out),
                          "progress": False, "suite_version": "v0", **kw})


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    return out, run_eval(_cmd(out))


def _outcomes(info) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in info["episodes"]]


def test_wilson_interval_matches_known_values():
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=5e-5)
    assert wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=5e-5)
    assert wilson_interval(10, 20) == pytest.approx((0.2993, 0.7007), abs=5e-5)
    assert wilson_interval(1, 5) == pytest.approx((0.0362, 0.6245), abs=5e-5)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_eval_info_has_every_field_on_evaluation_seeds(evaluated):
    out, info = evaluated
    on_disk = json.loads((out / "eval_info.json").read_text())
    assert on_disk == info
    assert info["checkpoint_ids"] == {"policy": "scripted:privileged", "corrector": None}
    assert info["config"]["runtime"]["tau"] == 0.8 and info["config"]["perturbation"] is False
    assert len(info["provenance"]["git_commit"]) == 40
    assert len(info["episodes"]) == 4
    for r in info["episodes"]:
        assert r["seed"] >= 1_000_000 and r["seed"] == EVAL_FIRST_SEED + r["trial"]
        assert set(r["variation"]) and r["perturbation"] is None
        for key in ("success", "failure_reason", "time_to_success_s", "peak_contact_force_n",
                    "mean_contact_force_n", "safety_events", "gate_activations", "chunk_latency_s"):
            assert key in r, key
        assert (r["time_to_success_s"] is not None) == r["success"]
        assert r["peak_contact_force_n"] >= r["mean_contact_force_n"] > 0.5   # both tasks touch
        assert r["gate_activations"] == 0 and r["corrector_calls"] > 0       # no corrector: gate 0
        assert r["chunk_latency_s"]["max"] >= r["chunk_latency_s"]["median"] > 0
        assert (out / "episodes" / r["task"] / f"{r['seed']}.json").is_file()
    peel = [r for r in info["episodes"] if r["task"] == "peel_cucumber"]
    assert all(r["success"] and 1.0 < r["time_to_success_s"] < 60.0 for r in peel)
    t = info["tasks"]["peel_cucumber"]
    assert (t["successes"], t["episodes"]) == (2, 2)
    assert t["wilson_95"] == pytest.approx(list(wilson_interval(2, 2)))
    k = sum(r["success"] for r in info["episodes"])
    assert info["overall"]["successes"] == k and info["overall"]["wilson_95"] == pytest.approx(
        list(wilson_interval(k, 4)))


def test_rerun_skips_finished_episodes_and_writes_the_same_file(evaluated, tmp_path, monkeypatch):
    out, info = evaluated
    before = (out / "eval_info.json").read_bytes()
    ran = []
    real_run = TaskRunner.run
    monkeypatch.setattr(TaskRunner, "run", lambda self, seed, draw=False: ran.append((self.task, seed)) or
                        real_run(self, seed, draw))
    assert run_eval(_cmd(out)) == info
    assert ran == [] and (out / "eval_info.json").read_bytes() == before
    # One more trial per task: only the new episodes run, the old records are kept as they are.
    more = run_eval(_cmd(out, trials=3))
    assert sorted(ran) == [(t, EVAL_FIRST_SEED + 2) for t in TASKS]
    assert [r for r in more["episodes"] if r["trial"] < 2] == info["episodes"]


def test_another_config_in_the_same_directory_is_refused(evaluated):
    out, _ = evaluated
    for change in ({"tau": 0.5}, {"perturbation": True}, {"latency_aware": True}, {"policy": "scripted:noisy"},
                   {"chunk_period_s": 0.25}):
        with pytest.raises(ValueError, match="another config"):
            run_eval(_cmd(out, **change))


def test_a_shorter_replanning_period_requests_chunks_that_often(tmp_path):
    info = run_eval(_cmd(tmp_path, tasks=("peel_cucumber",), trials=1, chunk_period_s=0.25))
    rec = info["episodes"][0]
    assert info["config"]["runtime"]["chunk_period_s"] == 0.25
    assert rec["chunks"]["requested"] >= 4 * int(rec["duration_s"]) - 1


def test_a_record_of_another_config_is_not_reused_but_rerun(tmp_path, monkeypatch):
    info = run_eval(_cmd(tmp_path, tasks=("pivot_box",), trials=1))
    path = tmp_path / "episodes" / "pivot_box" / f"{EVAL_FIRST_SEED}.json"
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "config_id": "0123456789abcdef"}))
    ran = []
    real_run = TaskRunner.run
    monkeypatch.setattr(TaskRunner, "run", lambda self, seed, draw=False: ran.append(seed) or
                        real_run(self, seed, draw))
    again = run_eval(_cmd(tmp_path, tasks=("pivot_box",), trials=1))
    assert ran == [EVAL_FIRST_SEED] and _outcomes(again) == _outcomes(info)
    assert json.loads(path.read_text())["config_id"] == info["config_id"]


def test_a_moved_evaluation_of_a_moved_checkpoint_is_resumed_not_rerun(tmp_path, monkeypatch):
    # the episode config names a checkpoint by its module ids: copy checkpoint and evaluation
    # elsewhere and the finished episodes still count
    ckpt = save_policy(make_policy(), tmp_path / "a" / "ckpt")
    cmd = EvalCommand(policy=str(ckpt), tasks=("pivot_box",), trials=1, out=str(tmp_path / "a" / "eval"),
                      progress=False)
    info = run_eval(cmd)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    monkeypatch.setattr(TaskRunner, "run", lambda *a, **k: pytest.fail("a finished episode ran again"))
    moved = run_eval(dataclasses.replace(cmd, policy=str(tmp_path / "b" / "ckpt"), out=str(tmp_path / "b" / "eval")))
    assert moved["config_id"] == info["config_id"] and moved["episodes"] == info["episodes"]


def test_a_checkpoint_policy_sees_images_of_its_size_and_is_named_by_its_module_ids(tmp_path):
    policy = make_policy()
    policy.preset = dataclasses.replace(policy.preset, image_hw=(64, 96),
                                        video=dataclasses.replace(policy.preset.video, latent_hw=(8, 12)))
    path = save_policy(policy, tmp_path / "ckpt")
    cmd = EvalCommand(policy=str(path), out=str(tmp_path / "eval"))
    runner = TaskRunner("erase_whiteboard", cmd, render=False)
    runner.robot.reset(seed=EVAL_FIRST_SEED)
    assert {c: img.shape for c, img in runner.robot.observe()["images"].items()} == \
        {c: (64, 96, 3) for c in ("wrist", "front", "top")}
    runner.close()
    config = json.loads((path / "config.json").read_text())
    source = resolve_policy(cmd)
    assert (source.kind, source.name, source.image_size) == ("checkpoint", str(path), (96, 64))
    assert source.checkpoint_ids == {"policy": config["modules"], "corrector": None}
    # the loop requests a chunk as the checkpoint's own runs out (tiny: 8 actions), never holding still
    chunk_len = config["windows"]["chunk_len"]
    assert runtime_config(cmd, source).period_s == pytest.approx(chunk_len / 30) and chunk_len < 30
    assert runtime_config(_cmd(tmp_path), resolve_policy(_cmd(tmp_path))).period_s == 1.0   # a scripted policy: 1 s
    scripted = TaskRunner("erase_whiteboard", _cmd(tmp_path), render=False)   # reads no image: none rendered
    scripted.robot.reset(seed=EVAL_FIRST_SEED)
    assert "images" not in scripted.robot.observe()
    scripted.close()


def test_an_episode_that_raises_is_reported_and_the_others_are_kept(tmp_path, monkeypatch):
    real_run = TaskRunner.run

    def run(self, seed, draw=False):
        if seed == EVAL_FIRST_SEED:
            raise RuntimeError("simulated crash")
        return real_run(self, seed, draw)

    monkeypatch.setattr(TaskRunner, "run", run)
    with pytest.raises(RuntimeError, match="1 episodes failed.*pivot_box trial 0.*simulated crash"):
        run_eval(_cmd(tmp_path, tasks=("pivot_box",)))
    assert sorted(p.name for p in (tmp_path / "episodes" / "pivot_box").iterdir()) == [f"{EVAL_FIRST_SEED + 1}.json"]
    assert not (tmp_path / "eval_info.json").exists()       # no table over a partial set


def test_parallel_workers_give_the_records_of_one_worker(evaluated, tmp_path):
    _, one = evaluated
    two = run_eval(_cmd(tmp_path, workers=2))
    assert _outcomes(two) == _outcomes(one)


def test_video_of_the_first_episode(tmp_path):
    import av

    info = run_eval(_cmd(tmp_path, tasks=("pivot_box",), videos=1))
    first, second = info["episodes"]
    assert first["video"] == f"videos/pivot_box/{EVAL_FIRST_SEED}.mp4" and second["video"] is None
    with av.open(str(tmp_path / first["video"])) as f:
        frames = [x.to_ndarray(format="rgb24") for x in f.decode(video=0)]
    assert abs(len(frames) - 30 * first["duration_s"]) <= 2       # one frame per 30 Hz observation
    assert frames[0].shape[0] > 2 * 96 and frames[0].shape[1] >= 3 * 2 * 128   # three views over the plot
    assert list((tmp_path / "videos" / "pivot_box").iterdir()) == [tmp_path / first["video"]]


def test_predicted_wrench_is_the_active_chunks_row():
    chunks = [(np.zeros((3, 6)), np.arange(18.0).reshape(3, 6)), (np.zeros((3, 6)), None)]
    trace = {"t_s": np.arange(5) / 120, "chunk_id": np.array([-1, 0, 0, 0, 1]), "step": np.array([-1, 0, 2, 3, 0])}
    w = predicted_wrench(trace, chunks)
    assert np.isnan(w[0]).all() and np.isnan(w[3]).all() and np.isnan(w[4]).all()   # none, past the end, no prediction
    assert w[1].tolist() == list(range(6)) and w[2].tolist() == list(range(12, 18))


def test_cli_eval_prints_the_table_and_names_a_missing_policy(tmp_path, capsys):
    assert main(["eval", "--policy", "scripted:privileged", "--tasks", "peel_cucumber", "--trials", "1",
                 "--suite-version", "v0", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "peel_cucumber" in out and "1/1" in out and "overall" in out
    assert main(["eval", "--tasks", "peel_cucumber", "--out", str(tmp_path / "x")]) == 2
    assert "--policy" in capsys.readouterr().err


def _refusal(argv, capsys) -> str:
    """The one line a command refusing with rc 2 writes, after its 'fawam <command>: error: '."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err.split(": error: ", 1)[1].strip()


def test_a_scripted_spec_resolves_to_the_suites_chunk_and_the_default_suite():
    cmd = EvalCommand(policy="scripted")                    # bare `scripted` is scripted:noisy
    source = resolve_policy(cmd)
    assert (source.kind, source.name, source.chunk_len, source.image_size) == ("scripted", "noisy", 30, None)
    assert source.trained_suite is None and source.server_metadata is None
    assert source.checkpoint_ids == {"policy": "scripted:noisy", "corrector": None}
    assert with_suite_version(cmd, source).suite_version == DEFAULT_SUITE_VERSION


def test_eval_names_the_valid_scripted_modes_for_a_bad_one(tmp_path, capsys):
    said = _refusal(["eval", "--policy", "scripted:bogus", "--out", str(tmp_path / "out")], capsys)
    assert "unknown scripted mode 'bogus'" in said and all(f"scripted:{m}" in said for m in SCRIPTED_MODES)
    assert not (tmp_path / "out").exists()


def test_eval_parses_the_policy_spec_once(tmp_path, capsys, monkeypatch):
    import fawam.policies.load as load

    parsed = []
    real = load.parse_policy_spec
    monkeypatch.setattr(load, "parse_policy_spec", lambda spec: parsed.append(spec) or real(spec))
    assert main(["eval", "--policy", "scripted:privileged", "--tasks", "pivot_box", "--trials", "1",
                 "--suite-version", "v0", "--out", str(tmp_path), "--no-progress"]) == 0
    assert parsed == ["scripted:privileged"]
    assert json.loads((tmp_path / "eval_info.json").read_text())["checkpoint_ids"]["policy"] == "scripted:privileged"


def test_eval_and_serve_name_a_missing_checkpoint_alike(tmp_path, capsys):
    missing = str(tmp_path / "no" / "such" / "path")
    said = _refusal(["eval", "--policy", missing, "--tasks", "peel_cucumber", "--out", str(tmp_path / "out")], capsys)
    assert said == _refusal(["serve", "--policy", missing, "--port", "0"], capsys)
    assert said == f"policy checkpoint {missing} does not exist (or give scripted:<mode>)"
    assert not (tmp_path / "out").exists()


def _flip_a_tensor_byte(path):
    data = bytearray(path.read_bytes())
    data[-8] ^= 0xFF                                        # the last tensor's bytes, same size
    path.write_bytes(bytes(data))


def _flip_a_header_byte(path):
    data = bytearray(path.read_bytes())
    data[10] ^= 0xFF                                        # the JSON header after its 8-byte length
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("flip", [_flip_a_tensor_byte, _flip_a_header_byte])
def test_eval_refuses_a_damaged_checkpoint_like_serve_before_writing_anything(tmp_path, capsys, flip):
    path = save_policy(make_policy(), tmp_path / "ckpt")
    flip(path / "model.safetensors")
    out = tmp_path / "out"
    said = _refusal(["eval", "--policy", str(path), "--tasks", "erase_whiteboard", "--trials", "1",
                     "--out", str(out), "--no-progress"], capsys)
    assert said == _refusal(["serve", "--policy", str(path), "--port", "0"], capsys)
    assert "model.safetensors" in said and "damaged" in said
    assert not out.exists()                                 # no config.json, no episode started


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_killed_parallel_evaluation_leaves_no_worker_running(tmp_path, sig):
    import signal
    import subprocess
    import sys
    import time

    from test_collect import _alive, _children

    cmd = [sys.executable, "-m", "fawam", "eval", "--policy", "scripted:privileged", "--tasks", *TASKS,
           "--trials", "20", "--workers", "2", "--suite-version", "v0", "--no-progress", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline, workers = time.monotonic() + 120, []
    while time.monotonic() < deadline and proc.poll() is None and len(workers) < 2:
        workers = _children(proc.pid)
        time.sleep(0.2)
    assert proc.poll() is None and workers, "the evaluation finished before it could be killed"
    time.sleep(1.0)                                             # episodes under way
    workers = _children(proc.pid)
    proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=120)                                      # SIGTERM: the running episodes finish first
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers), f"workers outlived their evaluation ({sig})"
