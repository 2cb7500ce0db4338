"""Bad stores a hostile but fair user can hand collection and training, each named instead of being
counted as complete, simulated for nothing or refused whole (issue: hardening).

    damaged        a damaged episode (edited meta.json, a flipped byte, a lost meta.json) is not
                   complete: `fawam collect` names it and exits 1; with --repair it is removed and
                   collected again, and the run exits 0
    not writable   a root (or task directory) that is a file or read-only fails before any episode
                   runs, naming the path; `fawam collect` exits 2
    training       stages 0-2 and stage 3 train past a damaged episode with a warning and record it
                   in run.json's data (`skipped_damaged`)
"""

import errno
import json
import os
import shutil
import tempfile

import pytest
from synthetic_store import write_synthetic_store

from fawam.cli import main
from fawam.collect import pool
from fawam.collect.demos import collect
from fawam.collect.interventions import collect_interventions
from fawam.collect.pool import StoreNotWritableError, check_writable
from fawam.data.store import CorruptEpisodeWarning, EpisodeStore, load_episode

TASK = "erase_whiteboard"
SMALL = ["--image-width", "32", "--image-height", "24"]


def flip_byte(path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x5A
    path.write_bytes(bytes(data))


def edit_success(ep_dir) -> None:
    meta = json.loads((ep_dir / "meta.json").read_text())
    meta["success"] = not meta["success"]
    (ep_dir / "meta.json").write_text(json.dumps(meta, indent=1))


DAMAGE = {"flipped byte": lambda ep: flip_byte(ep / "frames" / "action.npy"),
          "edited meta.json": edit_success,
          "lost meta.json": lambda ep: (ep / "meta.json").unlink()}


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    s = collect(TASK, 3, root, workers=1, image_width=32, image_height=24, progress=False)
    assert s["complete"] == 3 and not s["damaged"]
    return root


def copy_store(src, tmp_path):
    shutil.copytree(src, tmp_path / "store")
    return tmp_path / "store"


def collect_cli(root, *more):
    return main(["collect", "--task", TASK, "--episodes", "3", "--root", str(root), "--workers", "1",
                 "--no-progress", *SMALL, *more])


# ---- a damaged episode is not complete ------------------------------------------------------------

@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_episode_makes_collection_exit_nonzero_naming_it(demos, tmp_path, capsys, damage):
    root = copy_store(demos, tmp_path)
    ep = EpisodeStore(root).path(TASK, 1)
    DAMAGE[damage](ep)
    assert collect_cli(root, "--json", str(tmp_path / "s.json")) == 1
    err = capsys.readouterr().err
    assert str(ep) in err and "--repair" in err
    s = json.loads((tmp_path / "s.json").read_text())[TASK]
    assert s["damaged"] == [str(ep)] and s["complete"] == 2 and s["missing"] == 1
    assert s["collected"] == 0 and s["repaired"] == []
    assert [p for p, _ in EpisodeStore(root).verify(TASK)] == [ep]          # left as it was, not collected over


def test_repair_removes_the_damaged_episodes_and_collects_them_again(demos, tmp_path, capsys):
    root = copy_store(demos, tmp_path)
    store = EpisodeStore(root)
    DAMAGE["edited meta.json"](store.path(TASK, 0))
    DAMAGE["lost meta.json"](store.path(TASK, 2))
    intact = (store.path(TASK, 1) / "meta.json").read_text()
    assert collect_cli(root, "--repair", "--json", str(tmp_path / "s.json")) == 0
    s = json.loads((tmp_path / "s.json").read_text())[TASK]
    assert s["repaired"] == [str(store.path(TASK, 0)), str(store.path(TASK, 2))]
    assert s["collected"] == 2 and s["complete"] == 3 and s["damaged"] == []
    assert "repaired" in capsys.readouterr().out
    assert not store.verify(TASK)
    assert [load_episode(p, images=False).meta["seed"] for p in store.episodes(TASK)] == [0, 1, 2]
    assert (store.path(TASK, 1) / "meta.json").read_text() == intact      # the intact one untouched


# ---- a store that cannot be written fails before any episode runs ------------------------------

@pytest.fixture
def no_episode_may_run(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("an episode was started")

    monkeypatch.setattr(pool, "_run_workers", refuse)


def test_a_root_that_is_a_file_fails_before_any_episode_with_exit_2(tmp_path, capsys, no_episode_may_run):
    root = tmp_path / "store"
    root.write_text("not a directory")
    assert collect_cli(root) == 2
    err = capsys.readouterr().err
    assert f"{root} is not a directory" in err
    assert root.read_text() == "not a directory"
    assert collect_cli(root / "deeper") == 2
    assert f"{root} is not a directory" in capsys.readouterr().err


def test_a_task_directory_that_is_a_file_is_named(tmp_path, no_episode_may_run):
    (tmp_path / TASK).write_text("")
    with pytest.raises(StoreNotWritableError, match=f"{tmp_path / TASK} is not a directory"):
        collect(TASK, 2, tmp_path, workers=1, progress=False)
    with pytest.raises(StoreNotWritableError, match=str(tmp_path / TASK)):
        collect_interventions(TASK, 2, tmp_path, progress=False)


def _read_only_by_access(monkeypatch, task_dir):
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if str(p) == str(task_dir) else real(p, mode, **kw))


def _read_only_by_probe(monkeypatch, task_dir):
    def refuse(*a, dir=None, **kw):      # what a read-only mount answers, whoever the user is
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dir))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)


@pytest.mark.parametrize("how", [_read_only_by_access, _read_only_by_probe], ids=["access", "probe write"])
def test_a_read_only_store_fails_before_any_episode_with_exit_2(tmp_path, capsys, monkeypatch, no_episode_may_run,
                                                                how):
    root = tmp_path / "store"
    (root / TASK).mkdir(parents=True)
    how(monkeypatch, root / TASK)
    assert collect_cli(root) == 2
    err = capsys.readouterr().err
    assert f"cannot collect into {root / TASK}" in err
    assert list((root / TASK).iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="permission bits do not bind root")
def test_a_directory_without_write_permission_is_refused(tmp_path):
    (tmp_path / TASK).mkdir()
    (tmp_path / TASK).chmod(0o555)
    try:
        with pytest.raises(StoreNotWritableError, match=str(tmp_path / TASK)):
            check_writable(tmp_path, TASK)
    finally:
        (tmp_path / TASK).chmod(0o755)


def test_the_check_leaves_nothing_behind_in_a_writable_store(tmp_path):
    check_writable(tmp_path / "new", TASK)
    assert list((tmp_path / "new" / TASK).iterdir()) == []


def test_a_complete_read_only_store_is_only_checked_not_written(demos, monkeypatch, capsys):
    _read_only_by_probe(monkeypatch, None)
    assert collect_cli(demos) == 0           # nothing to collect: nothing to write
    assert "3/3 complete" in capsys.readouterr().out


# ---- training records what it skipped ------------------------------------------------------------

def test_stages_0_to_2_train_past_a_damaged_episode_and_record_it(tmp_path):
    from fawam.train.stages import RunOptions, build_stage
    from fawam.train.trainer import run_stage

    paths = write_synthetic_store(tmp_path / "store", seeds=(0, 1, 2, 9), frames=12)
    flip_byte(paths[1] / "frames" / "action.npy")
    opts = RunOptions(stage="ae", preset="tiny", data=str(tmp_path / "store"), out=str(tmp_path / "run"),
                      overrides={"steps": 2, "log_every": 1, "ckpt_every": 2, "eval_every": 0})
    with pytest.warns(CorruptEpisodeWarning, match="episode_000001"):
        stage = build_stage(opts)
    run_stage(stage, opts.run_dir, progress=False)
    data = json.loads((opts.run_dir / "run.json").read_text())["data"]
    assert list(data["skipped_damaged"]) == [str(paths[1])]
    assert "action.npy" in data["skipped_damaged"][str(paths[1])]
    assert data["train_seeds"] == {TASK: [0, 2]} and data["heldout_seeds"] == {TASK: [9]}


@pytest.fixture(scope="module")
def interventions(tmp_path_factory):
    root = tmp_path_factory.mktemp("interventions")
    s = collect_interventions("wipe_vase", 3, root, policy="scripted:noisy", progress=False)
    assert s["complete"] == 3 and s["intervention_frames"] > 0
    return root


@pytest.mark.filterwarnings("ignore::fawam.train.stages.NoHeldOutWarning")     # three seeds, none held out
def test_stage_3_trains_past_a_damaged_episode_and_records_it(interventions, tmp_path):
    from fawam.models.force import ForceEncoderConfig
    from fawam.models.residual import ResidualConfig
    from fawam.train.residual import residual_stage

    root = copy_store(interventions, tmp_path)
    ep = EpisodeStore(root).path("wipe_vase", 2)
    edit_success(ep)
    config = ResidualConfig(force=ForceEncoderConfig(hidden_dim=32, out_dim=16))
    with pytest.warns(CorruptEpisodeWarning, match="episode_000002"):
        stage = residual_stage(root, config, force_encoder="fresh")
    data = stage.config["data"]
    assert list(data["skipped_damaged"]) == [str(ep)] and "edited" in data["skipped_damaged"][str(ep)]
    assert data["train_episodes"] == 2


def test_intervention_collection_names_and_repairs_a_damaged_episode(interventions, tmp_path, capsys):
    root = copy_store(interventions, tmp_path)
    ep = EpisodeStore(root).path("wipe_vase", 0)
    flip_byte(ep / "frames" / "residual.npy")
    cmd = ["collect", "--interventions", "--task", "wipe_vase", "--episodes", "3", "--intervention-root", str(root),
           "--workers", "1", "--no-progress"]
    assert main(cmd) == 1
    assert str(ep) in capsys.readouterr().err
    assert main([*cmd, "--repair"]) == 0
    assert not EpisodeStore(root).verify("wipe_vase")
    assert load_episode(ep, images=False).meta["seed"] == 500_000
