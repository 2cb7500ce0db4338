"""Training given damaged or thin inputs: a damaged checkpoint is skipped on resume (with a warning
naming it) or refused with an error naming the run; a store with nothing held out trains with a
warning saying so, and the run records it.

The tiny autoencoder stage on a synthetic store, a few steps: the whole file takes seconds.
"""

import csv
import json
import shutil
import warnings

import numpy as np
import pytest
import torch

from fawam.train.stages import NoHeldOutWarning, RunOptions, build_stage
from fawam.policies.checkpoint import CheckpointDamagedError
from fawam.train.trainer import CheckpointDamagedWarning, Trainer, run_stage
from synthetic_store import write_synthetic_store

FAST = {"steps": 6, "ckpt_every": 3, "log_every": 1, "eval_every": 0, "keep_checkpoints": 2}


def ae_options(tmp, store="store", run="run"):
    return RunOptions(stage="ae", preset="tiny", data=str(tmp / store), out=str(tmp / run), overrides=dict(FAST))


@pytest.fixture(scope="module")
def ae_run(tmp_path_factory):
    """A finished 6-step autoencoder run with checkpoints at steps 3 and 6."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("ae_run")
    write_synthetic_store(tmp / "store", tasks=("erase_whiteboard",), seeds=(0, 1, 9), frames=12)
    run_stage(build_stage(ae_options(tmp)), ae_options(tmp).run_dir, progress=False)
    return tmp


def copy_run(ae_run, tmp_path):
    """The run copied to tmp_path, its final/ removed (as if killed after the last checkpoint)."""
    run = tmp_path / "run" / "ae"
    shutil.copytree(ae_run / "run" / "ae", run)
    shutil.rmtree(run / "final")
    assert sorted(p.name for p in (run / "checkpoints").glob("step_*")) == ["step_0000003", "step_0000006"]
    return run


def losses(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return {int(r["step"]): float(r["loss"]) for r in csv.DictReader(f)}


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def flip_bytes(path):
    data = bytearray(path.read_bytes())
    data[-64:] = bytes(b ^ 0xFF for b in data[-64:])     # tensor bytes, same size
    path.write_bytes(bytes(data))


# ---- resume past a damaged checkpoint -----------------------------------------------------------

def test_a_truncated_latest_checkpoint_resumes_from_the_older_intact_one(ae_run, tmp_path):
    run = copy_run(ae_run, tmp_path)
    truncate(run / "checkpoints" / "step_0000006" / "model.safetensors")
    with pytest.warns(CheckpointDamagedWarning) as record:
        trainer = Trainer(build_stage(ae_options(ae_run)), run, progress=False)
    message = str(record[0].message)
    assert "step_0000006 is damaged (SafetensorError" in message
    assert "from the older checkpoint step_0000003" in message
    result = trainer.fit()
    assert result["resumed_from"] == 3 and result["step"] == 6
    assert len(result["damaged_checkpoints"]) == 1 and "step_0000006" in result["damaged_checkpoints"][0]
    # Resumed from step 3, the run repeats the uninterrupted curve and rewrites step 6 intact.
    original, resumed = losses(ae_run / "run" / "ae"), losses(run)
    assert sorted(resumed) == list(range(1, 7))
    np.testing.assert_allclose([resumed[s] for s in range(1, 7)], [original[s] for s in range(1, 7)], rtol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CheckpointDamagedWarning)
        assert Trainer(build_stage(ae_options(ae_run)), run, progress=False).step == 6


@pytest.mark.parametrize("damage", ["flipped weights", "edited config", "truncated optimizer", "edited step"])
def test_each_part_of_a_checkpoint_is_checked_before_resuming_from_it(ae_run, tmp_path, damage):
    run = copy_run(ae_run, tmp_path)
    ckpt = run / "checkpoints" / "step_0000006"
    if damage == "flipped weights":
        flip_bytes(ckpt / "model.safetensors")
    elif damage == "edited config":
        config = json.loads((ckpt / "config.json").read_text())
        config["model"]["autoencoder"]["latent_channels"] += 1
        (ckpt / "config.json").write_text(json.dumps(config))
    elif damage == "truncated optimizer":
        truncate(ckpt / "training_state" / "optimizer.pt")
    else:
        (ckpt / "training_state" / "trainer_state.json").write_text(json.dumps({"step": 5, "epoch": 0.0}))
    with pytest.warns(CheckpointDamagedWarning, match="step_0000006"):
        assert Trainer(build_stage(ae_options(ae_run)), run, progress=False).step == 3


def test_with_no_intact_checkpoint_resume_stops_with_an_error_naming_the_run(ae_run, tmp_path):
    run = copy_run(ae_run, tmp_path)
    truncate(run / "checkpoints" / "step_0000006" / "model.safetensors")
    flip_bytes(run / "checkpoints" / "step_0000003" / "model.safetensors")
    with pytest.raises(CheckpointDamagedError, match="no intact checkpoint") as e:
        Trainer(build_stage(ae_options(ae_run)), run, progress=False)
    assert str(run) in str(e.value) and "step_0000003" in str(e.value) and "step_0000006" in str(e.value)


# ---- nothing held out ---------------------------------------------------------------------------

def test_a_store_with_nothing_held_out_warns_and_the_run_records_it(tmp_path):
    write_synthetic_store(tmp_path / "store", tasks=("erase_whiteboard",), seeds=(0, 1), frames=12)
    opts = ae_options(tmp_path)
    with pytest.warns(NoHeldOutWarning) as record:
        stage = build_stage(opts)
    assert len(record) == 1
    message = str(record[0].message)
    assert "seed % 10 == 9" in message and "--episodes 10" in message
    result = run_stage(stage, opts.run_dir, progress=False)
    assert result["val_loss"] is None and result["heldout_episodes"] == 0
    assert json.loads((opts.run_dir / "run.json").read_text())["data"]["heldout_episodes"] == 0


def test_a_store_with_held_out_episodes_does_not_warn(ae_run):
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoHeldOutWarning)
        stage = build_stage(ae_options(ae_run))
    assert stage.info["heldout_episodes"] == 1
