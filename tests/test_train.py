"""The trainer (src/fawam/train): the three stages chained on a synthetic store, checkpoints,
resume after a kill, DDP across two CPU processes (gloo), refusal of foreign checkpoints.

Tiny preset, a few steps each; the subprocess tests start fresh Python processes (torch import
dominates). The whole file takes well under two minutes on two cores.
"""

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fawam.policies.checkpoint import CheckpointMismatchError, load_modules, read_config, save_pretrained
from fawam.policies.fawam_policy import FawamPolicy
from fawam.train.stages import RunOptions, build_stage
from fawam.train.trainer import Trainer, configure_optimizer, run_stage
from synthetic_store import write_synthetic_store

TASKS = ("erase_whiteboard", "wipe_vase")
FAST = {"steps": 6, "ckpt_every": 3, "log_every": 1, "eval_every": 0}


def opts(tmp, stage, **kw):
    return RunOptions(stage=stage, preset="tiny", data=str(tmp / "store"), out=str(tmp / "run"),
                      overrides=dict(FAST, **kw.pop("overrides", {})), **kw)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("tiny")
    write_synthetic_store(tmp / "store", tasks=TASKS, seeds=(0, 1, 2, 9), frames=40)
    results = {s: run_stage(build_stage(opts(tmp, s)), opts(tmp, s).run_dir, progress=False)
               for s in ("ae", "video", "action")}
    return tmp, results


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def obs_from_store(tmp, t=10):
    from fawam.data.store import EpisodeStore, load_episode
    from fawam.data.windows import EpisodeTimeline

    ep = load_episode(EpisodeStore(tmp / "store").episodes("wipe_vase")[-1])
    tl = EpisodeTimeline.from_episode(ep)
    return {"images": {c: v[t] for c, v in ep.images().items()}, "wrench": tl.wrench_window(t).astype(np.float32),
            "proprio": ep.frames["proprio"][t], "instruction": ep.meta["instruction"]}


#################################################################################
#                         Stages chained into a policy                          #
#################################################################################

def test_three_stages_chain_into_one_complete_policy_directory(tiny_run):
    tmp, results = tiny_run
    run = tmp / "run"
    for stage, prefixes in (("ae", {"autoencoder"}), ("video", {"autoencoder", "video"}),
                            ("action", {"autoencoder", "video", "action"})):
        cfg = read_config(run / stage / "final")
        assert cfg["stage"] == stage and set(cfg["modules"]) == prefixes
        assert results[stage]["step"] == 6
        r = rows(run / stage / "metrics.csv")
        assert [int(x["step"]) for x in r] == list(range(1, 7)) and all(float(x["loss"]) > 0 for x in r)
    assert set(rows(run / "action" / "metrics.csv")[0]) >= {"loss", "action", "force", "lr", "grad_norm"}
    cfg = read_config(run / "action" / "final")
    assert cfg["data"]["heldout_seeds"] == {t: [9] for t in TASKS}
    assert cfg["data"]["train_seeds"] == {t: [0, 1, 2] for t in TASKS}
    assert cfg["windows"]["action_repr"] == "delta" and cfg["windows"]["chunk_len"] == 8
    assert Path(results["ae"]["latent_cache"]).is_dir()
    norm = json.loads((run / "action" / "final" / "normalizer.json").read_text())
    assert set(norm["stats"]) == {"latent", "action", "proprio", "wrench"}
    assert all(set(s) >= {"mean", "std", "q01", "q99"} for s in norm["stats"].values())


def test_stage_2_freezes_the_video_model_and_the_autoencoder(tiny_run):
    tmp, _ = tiny_run
    run = tmp / "run"
    ids = {s: read_config(run / s / "final")["modules"] for s in ("ae", "video", "action")}
    assert ids["action"]["video"] == ids["video"]["video"]              # unchanged by stage 2 training
    assert ids["action"]["autoencoder"] == ids["video"]["autoencoder"] == ids["ae"]["autoencoder"]
    stage = build_stage(opts(tmp, "action", run_name="probe"))
    opt = configure_optimizer(stage.trainable, stage.cfg)
    in_opt = {id(p) for g in opt.param_groups for p in g["params"]}
    assert in_opt == {id(p) for p in stage.trainable.parameters()}
    assert not any(p.requires_grad for p in stage.train_module.video.parameters())
    stage.train_module.train()
    assert not stage.train_module.video.training                       # stays in eval mode


def test_checkpoint_round_trip_reproduces_the_policys_outputs_exactly(tiny_run, tmp_path):
    tmp, _ = tiny_run
    final = tmp / "run" / "action" / "final"
    obs = obs_from_store(tmp)
    a = FawamPolicy.from_pretrained(final)
    first = a.predict_chunk(obs)
    # Re-save the loaded weights, load them again: the chunk is bit-identical.
    save_pretrained(tmp_path / "copy", read_config(final), {"autoencoder": a.autoencoder, "video": a.video,
                                                            "action": a.action}, a.normalizer)
    b = FawamPolicy.from_pretrained(tmp_path / "copy")
    second = b.predict_chunk(obs)
    assert np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])
    assert first[0].shape == (8, 6) and first[1].shape == (8, 6)


def test_a_decoder_reading_c_t_as_a_token_trains_and_loads_as_a_policy_whose_chunk_the_wrench_moves(tiny_run,
                                                                                                      tmp_path):
    tmp, _ = tiny_run
    o = dataclasses.replace(opts(tmp, "action", force_entry="token"), out=str(tmp_path),
                            init=str(tmp / "run" / "video" / "final"))
    run_stage(build_stage(o), o.run_dir, progress=False)
    assert read_config(o.run_dir / "final")["model"]["action"]["force_entry"] == "token"
    policy = FawamPolicy.from_pretrained(o.run_dir / "final")
    assert policy.action.force_token is not None and policy.action.force_mlps is None
    obs = obs_from_store(tmp)
    actions, _ = policy.predict_chunk(obs)
    pushed, _ = policy.predict_chunk({**obs, "wrench": -obs["wrench"]})
    assert actions.shape == (8, 6) and not np.allclose(actions, pushed)


def test_every_checkpoint_records_its_policy_type_and_one_written_before_loads_by_its_stage(tiny_run, tmp_path):
    from fawam.policies.load import load_checkpoint

    tmp, _ = tiny_run
    assert all(read_config(tmp / "run" / s / "final")["policy_type"] == "fawam" for s in ("ae", "video", "action"))
    old = tmp_path / "old"
    shutil.copytree(tmp / "run" / "action" / "final", old)
    cfg = json.loads((old / "config.json").read_text())
    del cfg["policy_type"]                                             # as written before the field existed
    (old / "config.json").write_text(json.dumps(cfg))
    assert isinstance(load_checkpoint(str(old)), FawamPolicy)
    assert "policy_type" not in read_config(old)                      # reading never writes


def test_the_stage_table_types_every_stage_as_a_checkpoint_without_policy_type_is_typed():
    from fawam.policies.load import CORRECTOR_TYPE, POLICY_TYPES, policy_type_of
    from fawam.presets import STAGES
    from fawam.train.table import STAGE_TABLE, stage_entry

    assert set(STAGES) <= set(STAGE_TABLE)                             # every stage of TrainPreset has its row
    for name, entry in STAGE_TABLE.items():
        assert policy_type_of({"stage": name}) == entry.policy_type
        assert entry.policy_type in {*POLICY_TYPES, CORRECTOR_TYPE}
    assert policy_type_of({"stage": "vla", "policy_type": "fawam"}) == "fawam"   # a recorded type decides
    assert stage_entry("residual").run_name(RunOptions("residual", "tiny", "d", "o", variant="res_only")) == \
        "residual_res_only"
    with pytest.raises(ValueError, match="valid stages"):
        stage_entry("stage4")


#################################################################################
#                              Refusing foreign state                           #
#################################################################################

def test_resuming_a_run_with_another_configuration_is_refused(tiny_run):
    tmp, _ = tiny_run
    stage = build_stage(opts(tmp, "video", overrides={"lr": 5e-4}))
    with pytest.raises(CheckpointMismatchError, match="train.lr"):
        Trainer(stage, opts(tmp, "video").run_dir, progress=False)


def test_the_cosine_schedule_decays_to_zero_at_the_last_step_and_fixes_the_steps_of_a_resume(tiny_run, tmp_path):
    from fawam.presets import StageConfig
    from fawam.train.trainer import lr_factor

    f = lr_factor(StageConfig(steps=110, warmup_steps=10, schedule="cosine"))
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0) and f(60) == pytest.approx(0.5)
    assert f(110) == pytest.approx(0.0, abs=1e-12) and lr_factor(StageConfig(steps=110, warmup_steps=10))(110) == 1.0
    with pytest.raises(ValueError, match="schedule"):
        StageConfig(schedule="linear").validate()
    tmp, _ = tiny_run
    o = dataclasses.replace(opts(tmp, "video", overrides={"schedule": "cosine", "warmup_steps": 2, "steps": 12}), out=str(tmp_path),
                            init=str(tmp / "run" / "ae" / "final"))
    run_stage(build_stage(o), o.run_dir, progress=False)
    lrs = [float(r["lr"]) for r in rows(o.run_dir / "metrics.csv")]
    assert lrs[-1] < lrs[len(lrs) // 2] < max(lrs)
    longer = dataclasses.replace(o, overrides={**o.overrides, "steps": 16})
    with pytest.raises(CheckpointMismatchError, match="train.steps"):    # the decay is laid over the steps
        Trainer(build_stage(longer), longer.run_dir, progress=False)


def test_a_run_written_before_a_config_field_existed_compares_equal_only_at_its_default():
    from fawam.policies.checkpoint import config_differences

    old = {"model": {"action": {"hidden_dim": 96}}, "train": {"lr": 1e-4}}
    now = {"model": {"action": {"hidden_dim": 96, "force_entry": "adaln"}}, "train": {"lr": 1e-4, "schedule": "constant"}}
    assert config_differences(old, now) == []
    now["model"]["action"]["force_entry"] = "token"
    assert config_differences(old, now) == ["model.action.force_entry: checkpoint 'adaln', expected 'token'"]
    assert config_differences({"a": 1}, {"a": 1, "b": 2}) == ["b: checkpoint '<absent>', expected 2"]


def test_a_later_stage_refuses_an_earlier_checkpoint_of_another_model_config(tiny_run, tmp_path):
    tmp, _ = tiny_run
    foreign = tmp_path / "ae_other"
    shutil.copytree(tmp / "run" / "ae" / "final", foreign)
    cfg = json.loads((foreign / "config.json").read_text())
    cfg["model"]["autoencoder"]["channels"] = [8, 16, 32]
    (foreign / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointMismatchError, match="model.autoencoder.channels"):
        build_stage(opts(tmp, "video", run_name="v_foreign", init=str(foreign)))


def test_weights_that_do_not_fit_are_refused_before_anything_is_loaded(tiny_run):
    tmp, _ = tiny_run
    from fawam.models import ActionDiT, ConvAutoencoder
    from fawam.presets import model_preset

    p = model_preset("tiny")
    ae = ConvAutoencoder(p.autoencoder)
    before = {k: v.clone() for k, v in ae.state_dict().items()}
    wide = ActionDiT(dataclasses.replace(p.action, hidden_dim=32))    # another size than the checkpoint
    with pytest.raises(CheckpointMismatchError, match="shape") as e:
        load_modules(tmp / "run" / "action" / "final", {"autoencoder": ae, "action": wide})
    assert "Nothing was loaded" in str(e.value)
    assert all(torch.equal(before[k], v) for k, v in ae.state_dict().items())   # the fitting part untouched too


#################################################################################
#                         Subprocesses: kill/resume, DDP                        #
#################################################################################

def _cli(tmp, *args, nproc=1, port=None):
    base = ["--preset", "tiny", "--data", str(tmp / "store"), "--no-progress", "--threads", "1", *args]
    if nproc == 1:
        return [sys.executable, "-m", "fawam", "train", *base]
    return [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", str(nproc),
            "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
            "--main_process_port", str(port), "-m", "fawam", "train", *base]


ENV = dict(os.environ, OMP_NUM_THREADS="1")


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_killed_run_resumes_from_its_saved_step_on_the_uninterrupted_curve(tiny_run, tmp_path):
    tmp, _ = tiny_run
    common = ["--stage", "video", "--init", str(tmp / "run" / "ae" / "final"), "--out", str(tmp_path),
              "--log-every", "1", "--ckpt-every", "5", "--eval-every", "0"]
    # The run to kill is configured far longer than it will live; steps may change on resume.
    proc = subprocess.Popen(_cli(tmp, *common, "--run-name", "killed", "--steps", "100000"), env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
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
    assert not (tmp_path / "killed" / "final").exists()
    steps = str(saved_step + 8)
    resumed = subprocess.run(_cli(tmp, *common, "--run-name", "killed", "--steps", steps), env=ENV,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["resumed_from"] == saved_step
    straight = subprocess.run(_cli(tmp, *common, "--run-name", "straight", "--steps", steps), env=ENV,
                              capture_output=True, text=True, timeout=300)
    assert straight.returncode == 0, straight.stderr
    a, b = rows(tmp_path / "killed" / "metrics.csv"), rows(tmp_path / "straight" / "metrics.csv")
    assert [int(r["step"]) for r in a] == [int(r["step"]) for r in b] == list(range(1, int(steps) + 1))
    np.testing.assert_allclose([float(r["loss"]) for r in a], [float(r["loss"]) for r in b], rtol=1e-6)


def _checkpointed_step(run_dir) -> int:
    latest = run_dir / "checkpoints" / "latest"
    return json.loads((latest.parent / latest.read_text().strip() / "training_state" /
                       "trainer_state.json").read_text())["step"]


def test_sigterm_stops_a_run_after_the_step_under_way_with_that_steps_checkpoint(tiny_run, tmp_path):
    tmp, _ = tiny_run
    common = ["--stage", "video", "--init", str(tmp / "run" / "ae" / "final"), "--out", str(tmp_path),
              "--run-name", "termed", "--log-every", "1", "--ckpt-every", "100000", "--eval-every", "0"]
    proc = subprocess.Popen(_cli(tmp, *common, "--steps", "100000"), env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    metrics, t0 = tmp_path / "termed" / "metrics.csv", time.time()
    while not (metrics.exists() and len(rows(metrics)) >= 3):        # no periodic checkpoint yet
        assert proc.poll() is None, proc.stderr.read()
        assert time.time() - t0 < 120, "three steps took over 2 minutes"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "stopped by SIGTERM" in err and "the same command resumes" in err, err
    saved = _checkpointed_step(tmp_path / "termed")
    assert saved == int(rows(metrics)[-1]["step"]) >= 3 and not (tmp_path / "termed" / "final").exists()
    trained = float(rows(metrics)[-1]["elapsed_s"])
    resumed = subprocess.run(_cli(tmp, *common, "--steps", str(saved + 2)), env=ENV, capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    info = json.loads(resumed.stdout)
    assert info["resumed_from"] == saved and info["train_seconds_before"] == round(trained, 1)
    assert [int(r["step"]) for r in rows(metrics)] == list(range(1, saved + 3))


def test_the_training_time_of_a_resumed_run_sums_each_process_up_to_its_last_kept_row():
    from fawam.train.resume import trained_seconds

    # process 1 logged to 30 s (its later rows truncated on resume), process 2 to 12.5 s, process 3 to 4 s
    elapsed = ["10.0", "20.0", "30.0", "2.5", "12.5", "", "1.0", "4.0"]
    assert trained_seconds([{"step": str(i), "elapsed_s": e} for i, e in enumerate(elapsed)]) == 46.5
    assert trained_seconds([]) == 0.0


def test_sigterm_in_a_lockstep_checkpoints_every_run_and_the_resumed_runs_are_bit_for_bit(tiny_run, tmp_path,
                                                                                        monkeypatch):
    from fawam.train.resume import TrainingStopped
    from fawam.train.trainer import run_stages_together

    tmp, _ = tiny_run
    pair = [dataclasses.replace(opts(tmp, "action", run_name=n, overrides={"ckpt_every": 100}), out=str(tmp_path),
                                init=str(tmp / "run" / "video" / "final")) for n in ("a", "b")]
    stages = [build_stage(o) for o in pair]
    data, collate, calls = stages[0].train_data, stages[0].train_data.collate, []

    def collate_then_sigterm(idx):                   # the signal arrives during run a's second step
        calls.append(idx)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return collate(idx)

    monkeypatch.setattr(data, "collate", collate_then_sigterm)
    with pytest.raises(TrainingStopped, match="stopped by SIGTERM"):
        run_stages_together(stages, [o.run_dir for o in pair], progress=False)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL           # the handler is put back
    assert [_checkpointed_step(o.run_dir) for o in pair] == [2, 2]     # b finished the round too
    res = run_stages_together([build_stage(o) for o in pair], [o.run_dir for o in pair], progress=False)
    assert [r["resumed_from"] for r in res] == [2, 2]
    ref = _weights(tmp / "run" / "action")
    for o in pair:
        w = _weights(o.run_dir)
        assert w.keys() == ref.keys() and all(torch.equal(w[k], ref[k]) for k in w), o.run_name


def test_two_gloo_processes_give_the_one_process_loss_curve_on_the_same_global_batch(tiny_run, tmp_path):
    tmp, _ = tiny_run
    # Stage 2: its masked loss is where a naive pooled mean would make the split matter.
    common = ["--stage", "action", "--init", str(tmp / "run" / "video" / "final"), "--steps", "6",
              "--batch-size", "8", "--log-every", "1", "--ckpt-every", "100", "--eval-every", "0"]
    one = subprocess.run(_cli(tmp, *common, "--out", str(tmp_path / "one")), env=ENV, capture_output=True,
                         text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    two = subprocess.run(_cli(tmp, *common, "--out", str(tmp_path / "two"), nproc=2, port=_free_port()),
                         env=ENV, capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr[-3000:]
    info = json.loads(two.stdout[two.stdout.index("{"):])
    assert info["num_processes"] == 2 and info["local_batch"] == 4 and "MULTI_CPU" in info["distributed_type"]
    a, b = rows(tmp_path / "one" / "action" / "metrics.csv"), rows(tmp_path / "two" / "action" / "metrics.csv")
    for key in ("loss", "action", "force", "grad_norm"):
        np.testing.assert_allclose([float(r[key]) for r in a], [float(r[key]) for r in b], rtol=1e-4, err_msg=key)


def _weights(run_dir):
    from safetensors.torch import load_file

    return load_file(run_dir / "final" / "model.safetensors")


def test_variants_trained_in_lockstep_are_bit_for_bit_the_runs_trained_alone(tiny_run, tmp_path):
    from fawam.train.trainer import run_stages_together

    tmp, _ = tiny_run
    video = str(tmp / "run" / "video" / "final")
    ge_act = {"use_force_obs": False, "predict_wrench": False}
    alone = dataclasses.replace(opts(tmp, "action", run_name="ge_act", **ge_act), out=str(tmp_path / "alone"),
                                init=video)
    run_stage(build_stage(alone), alone.run_dir, progress=False)
    pair = [dataclasses.replace(opts(tmp, "action"), out=str(tmp_path / "together"), init=video),
            dataclasses.replace(alone, out=str(tmp_path / "together"))]
    res = run_stages_together([build_stage(o) for o in pair], [o.run_dir for o in pair], progress=False)
    for o, ref in zip(pair, (tmp / "run" / "action", alone.run_dir)):
        a, b = _weights(o.run_dir), _weights(ref)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), o.run_name
        assert [r["loss"] for r in rows(o.run_dir / "metrics.csv")] == [r["loss"] for r in rows(ref / "metrics.csv")]
    memo = res[0]["feature_memo"]
    # one video forward per step for both; the last step's is evicted by the first run's held-out
    # pass at the end (more batches than the memo holds at this batch size)
    assert memo["hits"] >= FAST["steps"] - 1 and memo["misses"] >= FAST["steps"], memo


def test_a_feature_memo_serves_only_the_same_inputs_under_the_same_weights():
    from fawam.train.stages import FeatureMemo

    memo, x = FeatureMemo(size=2), torch.arange(6.0)
    calls = []
    get = lambda key: memo.get(key, lambda: calls.append(key) or len(calls))  # noqa: E731
    assert get(FeatureMemo.key("w1", x)) == get(FeatureMemo.key("w1", x.clone())) == 1
    assert get(FeatureMemo.key("w2", x)) == 2                     # other weights
    assert get(FeatureMemo.key("w1", x + 1e-6)) == 3              # other bytes
    assert get(FeatureMemo.key("w1", x.reshape(2, 3))) == 4       # other shape, same bytes
    assert get(FeatureMemo.key("w1", x)) == 5                     # evicted (size 2): computed again
    assert memo.counts() == {"hits": 1, "misses": 5}


def test_held_out_evaluation_writes_metrics_baselines_pngs_and_provenance(tiny_run):
    from fawam.train.evaluate import evaluate_run

    tmp, _ = tiny_run
    report = evaluate_run(opts(tmp, "action"), max_windows=12, pngs=2)
    saved = json.loads(Path(report["summary"]["json"]).read_text())
    wm, dec = saved["world_model"], saved["decoder"]
    steps = saved["config"]["sampling"]["video_steps"]
    assert {f"latent_{steps}_steps", "latent_1_step", f"pixel_{steps}_steps", "pixel_1_step"} <= set(wm)
    assert wm["latent_1_step"]["copy_last_mse"] > 0 and "margin" in wm["latent_1_step"]
    assert len(dec["action_mse_per_dim"]) == 6 and len(dec["wrench_mse_per_dim"]) == 6
    assert dec["hold_wrench_mse_force_n2"] > 0
    assert saved["heldout_seeds"] == {t: [9] for t in TASKS} and saved["windows_evaluated"] == 12
    assert "git_commit" in saved["provenance"] and saved["config"]["stage"] == "action"
    assert len(saved["pngs"]) == 2 and all(Path(p).is_file() for p in saved["pngs"])
    # Decoder-only (ablations share the video model): the same decoder numbers, paired noise.
    only = evaluate_run(opts(tmp, "action"), out_path=tmp / "dec_only.json", max_windows=12, world_model=False)
    assert only["world_model"] == {} and only["decoder"]["action_mse_per_dim"] == dec["action_mse_per_dim"]


def test_the_cli_names_the_missing_previous_stage(tmp_path, capsys):
    from fawam.cli import main

    write_synthetic_store(tmp_path / "store", seeds=(0, 9), frames=12)
    code = main(["train", "--stage", "action", "--preset", "tiny", "--data", str(tmp_path / "store"), "--out",
                 str(tmp_path / "run"), "--no-progress", "--threads", "1"])
    assert code == 2
    assert "needs the 'video' stage's checkpoint" in capsys.readouterr().err
