"""The episode video decodes with one frame per recorded frame; the plot is a real PNG; a failure
writes nothing: no partial file, no empty output directory."""

from __future__ import annotations

import sys
from pathlib import Path

import av
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_store import synthetic_episode  # noqa: E402

from fawam.data import write_episode  # noqa: E402
from fawam.data.viz import plot_episode, render_episode_video  # noqa: E402


def test_video_has_every_frame_views_and_a_moving_cursor(tmp_path):
    ep = synthetic_episode(frames=20, h=24, w=32)
    path = write_episode(tmp_path, ep)
    out = render_episode_video(path, tmp_path / "ep.mp4", scale=2)
    with av.open(str(out)) as c:
        s = c.streams.video[0]
        assert s.average_rate == 30
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == 20
    H, W, _ = frames[0].shape
    assert W == 3 * 32 * 2 and H >= 24 * 2 + 120 and H % 2 == 0
    # The views sit on top: the first frame's left view is the wrist image, upscaled (lossy codec).
    wrist = ep["streams"]["frames"]["image.wrist"][0].repeat(2, 0).repeat(2, 1).astype(float)
    assert np.abs(frames[0][:48, :64].astype(float) - wrist).mean() < 40
    # The trace area changes between first and last frame only where the cursor moved.
    diff = np.abs(frames[0][48:].astype(int) - frames[-1][48:].astype(int)).sum(axis=(0, 2))
    cols = np.flatnonzero(diff > 2000)
    assert cols.size and cols.max() - cols.min() > W * 0.6  # from the left end of the axes to the right


def test_plot_is_a_png(tmp_path):
    path = write_episode(tmp_path, synthetic_episode())
    out = plot_episode(path, tmp_path / "ep.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    assert img.shape[0] > 500 and img.shape[1] > 800


def test_viz_of_a_path_that_is_not_an_episode_fails_without_creating_the_output_directory(tmp_path, capsys):
    from fawam.cli import main

    (tmp_path / "not_an_episode").mkdir()
    for episode in (tmp_path / "missing", tmp_path / "not_an_episode"):
        assert main(["viz", str(episode), "--out", str(tmp_path / "out" / "viz")]) == 2
        assert "error" in capsys.readouterr().err
        assert not (tmp_path / "out").exists()
    assert main(["viz", str(tmp_path / "not_an_episode")]) == 2          # default output: the episode dir
    assert list((tmp_path / "not_an_episode").iterdir()) == []


def test_a_failure_while_writing_leaves_no_partial_file_and_no_directory(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    path = write_episode(tmp_path / "store", synthetic_episode(frames=6, h=24, w=32))

    def broken_frame(*args, **kwargs):
        raise RuntimeError("encoder failed")

    def broken_savefig(self, fname, *args, **kwargs):
        Path(fname).write_bytes(b"\x89PNG partial")
        raise OSError("disk full")

    monkeypatch.setattr(av.VideoFrame, "from_ndarray", broken_frame)
    with pytest.raises(RuntimeError, match="encoder failed"):
        render_episode_video(path, tmp_path / "out" / "viz" / "ep.mp4")
    monkeypatch.setattr(Figure, "savefig", broken_savefig)
    with pytest.raises(OSError, match="disk full"):
        plot_episode(path, tmp_path / "out" / "viz" / "ep.png")
    assert not (tmp_path / "out").exists()
    (tmp_path / "kept").mkdir()                                          # an existing directory stays, empty
    with pytest.raises(OSError, match="disk full"):
        plot_episode(path, tmp_path / "kept" / "ep.png")
    assert list((tmp_path / "kept").iterdir()) == []
