"""Bad inputs a hostile but fair user can hand the episode store, each refused by name instead of
being trained on or shown (issue: hardening).

    meta.json      success / failure_reason / variation edited after writing: refused by every reader
    paths          a files entry that is absolute, climbs with '..' or is a symlink leading out
    training       the episode selection of stages 0-2 and the intervention listing of stage 3 skip
                   damaged episodes with one warning naming them
    collection     EpisodeStore.verify lists every damaged episode of a task, a lost meta.json too
    old episodes   written before meta.json carried a digest: still read, with a warning
"""

import hashlib
import json
import os

import numpy as np
import pytest
from synthetic_store import synthetic_episode, write_synthetic_store

from fawam.data.store import (CorruptEpisodeWarning, EpisodeCorruptError, EpisodeStore, load_episode, read_meta,
                              verify_episode, write_episode)
from fawam.data.viz import plot_episode
from fawam.data.windows import WindowConfig, select_episodes
from fawam.train.residual import intervention_episodes

TASK = "erase_whiteboard"
CFG = WindowConfig()


def meta_of(ep_dir) -> dict:
    return json.loads((ep_dir / "meta.json").read_text())


def write_meta(ep_dir, meta: dict, reseal: bool = False) -> None:
    """Rewrite meta.json; `reseal` recomputes its digest the way the store documents it (sha256 of
    the sorted, compact JSON of every other field), so that only the check under test can object."""
    if reseal:
        rest = {k: v for k, v in meta.items() if k != "meta_sha256"}
        meta["meta_sha256"] = hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":"))
                                             .encode()).hexdigest()
    (ep_dir / "meta.json").write_text(json.dumps(meta, indent=1))


def flip_byte(path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x5A
    path.write_bytes(bytes(data))


# ---- an edited meta.json -------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [("success", True), ("failure_reason", "timeout"),
                                         ("variation", {"board_height_m": 9.0}),
                                         ("variation", {"board_height_m": float("nan")})])
def test_an_edited_meta_field_is_refused_by_every_reader(tmp_path, field, value):
    paths = write_synthetic_store(tmp_path, seeds=(0, 1, 2, 9), failed_seeds=(1,))
    edited = paths[1]                                   # a failure, now claiming `value`
    meta = meta_of(edited)
    meta[field] = value
    write_meta(edited, meta)

    for read in (read_meta, verify_episode, load_episode):
        with pytest.raises(EpisodeCorruptError, match=r"episode_000001.*meta\.json.*(edited|not valid JSON)"):
            read(edited)
    with pytest.raises(EpisodeCorruptError, match="episode_000001"):
        plot_episode(edited, tmp_path / "ep.png")
    assert not (tmp_path / "ep.png").exists()
    assert [p for p, _ in EpisodeStore(tmp_path).verify(TASK)] == [edited]
    with pytest.warns(CorruptEpisodeWarning, match="episode_000001"):
        every = select_episodes(tmp_path, "all", CFG)
    assert sorted(r.seed for r in every) == [0, 2, 9]   # the success filter never sees the edit


# ---- paths confined to the episode directory -----------------------------------------------------

@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_a_file_entry_may_not_leave_the_episode_directory(tmp_path, how):
    ep_dir = write_episode(tmp_path / "store", synthetic_episode(TASK, 0, 0), fsync=False)
    original = np.load(ep_dir / "frames" / "action.npy")
    outside = tmp_path / "outside.npy"
    np.save(outside, np.full_like(original, 123.0))     # well-formed, matching shape and dtype
    meta = meta_of(ep_dir)
    info = dict(meta["files"]["frames/action.npy"], bytes=outside.stat().st_size,
                sha256=hashlib.sha256(outside.read_bytes()).hexdigest())
    if how == "symlink":
        entry = "frames/action.npy"
        (ep_dir / entry).unlink()
        os.symlink(outside, ep_dir / entry)
    else:
        entry = str(outside) if how == "absolute" else "../../../outside.npy"
        del meta["files"]["frames/action.npy"]
    meta["files"][entry] = info
    write_meta(ep_dir, meta, reseal=True)

    for read in (verify_episode, load_episode):
        with pytest.raises(EpisodeCorruptError, match=f"episode_000000.*{entry}.*outside the episode directory"):
            read(ep_dir)
    assert [p for p, _ in EpisodeStore(tmp_path / "store").verify()] == [ep_dir]


# ---- training skips damaged episodes -------------------------------------------------------------

def test_training_selection_skips_damaged_episodes_with_one_warning(tmp_path):
    paths = write_synthetic_store(tmp_path, seeds=(0, 1, 2, 3, 9))
    flip_byte(paths[1] / "frames" / "action.npy")
    (paths[2] / "meta.json").write_text('{"files": ')
    skipped = []
    with pytest.warns(CorruptEpisodeWarning) as caught:
        train = select_episodes(tmp_path, "train", CFG, skipped=skipped)
    assert [r.seed for r in train] == [0, 3]
    assert len(caught) == 1 and all(f"episode_{i}" in str(caught[0].message) for i in ("000001", "000002"))
    assert [p for p, _ in skipped] == [paths[1], paths[2]]
    assert "action.npy" in skipped[0][1]
    with pytest.warns(CorruptEpisodeWarning):
        assert [r.seed for r in select_episodes(tmp_path, "heldout", CFG)] == [9]


def test_stage_3_listing_skips_damaged_intervention_episodes(tmp_path):
    paths = []
    for i, seed in enumerate((0, 1, 2)):
        ep = synthetic_episode(TASK, i, seed)
        ep["meta"]["kind"] = "intervention"
        paths.append(write_episode(tmp_path, ep, fsync=False))
    flip_byte(paths[0] / "wrench" / "filtered.npy")
    meta = meta_of(paths[2])
    meta["seed"] = 9                                    # would move it to the held-out side
    write_meta(paths[2], meta)
    skipped = []
    with pytest.warns(CorruptEpisodeWarning) as caught:
        listed = intervention_episodes(tmp_path, skipped=skipped)
    assert [p for p, _ in listed] == [paths[1]]
    assert len(caught) == 1 and all(f"episode_{i}" in str(caught[0].message) for i in ("000000", "000002"))
    assert [p for p, _ in skipped] == [paths[0], paths[2]]


# ---- what collection can ask the store -----------------------------------------------------------

def test_verify_lists_every_damaged_episode_of_a_task(tmp_path):
    paths = write_synthetic_store(tmp_path, seeds=(0, 1, 2, 3))
    flip_byte(paths[0] / "frames" / "image.top.mp4")
    meta = meta_of(paths[1])
    meta["num_frames"] = 7
    write_meta(paths[1], meta)
    (paths[2] / "meta.json").unlink()                   # a directory under a real name, no meta.json
    text = (paths[3] / "meta.json").read_text()
    (paths[3] / "meta.json").write_text(text.replace('"num_frames": 40', '"num_frames": 1e999'))  # parses as inf
    (tmp_path / TASK / "episode_000009").write_text("not an episode")
    bad = EpisodeStore(tmp_path).verify(TASK)
    assert [p for p, _ in bad] == paths
    assert "image.top.mp4" in bad[0][1] and "edited" in bad[1][1] and "meta.json" in bad[2][1]
    assert "edited" in bad[3][1]


# ---- episodes written before the digest ----------------------------------------------------------

def test_an_episode_without_a_digest_loads_with_a_warning_only_if_it_predates_the_digest(tmp_path):
    ep_dir = write_episode(tmp_path, synthetic_episode(TASK, 0, 0), fsync=False)
    meta = meta_of(ep_dir)
    del meta["meta_sha256"]
    write_meta(ep_dir, meta)
    with pytest.raises(EpisodeCorruptError, match="meta.json.*digest"):
        load_episode(ep_dir)
    meta["schema_version"] = 1                          # as written before meta.json had a digest
    write_meta(ep_dir, meta)
    with pytest.warns(UserWarning, match=f"{TASK}.*schema_version 1.*unchecked"):
        assert load_episode(ep_dir, images=False).meta["seed"] == 0
    with pytest.warns(UserWarning, match="unchecked"):
        assert EpisodeStore(tmp_path).verify() == []
