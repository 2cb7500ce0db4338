"""The video of one evaluation rollout: what the policy saw, what it expected to feel, what it felt,
and when the corrector wanted to step in.

    write_rollout_video("videos/pivot_box/1000000.mp4", drawing, title="pivot_box seed 1000000: ...")

Top: the three camera views side by side (30 Hz, as the policy received them). Below, one plot of
the whole episode with a moving cursor: the measured filtered force (Fx, Fy, Fz, solid) beside the
decoder's predicted wrench for the same instant (dashed; the active chunk's W_j at each tick), and
under it the corrector's gate (10 Hz) with the threshold tau. As in fawam.data.viz, the plot is
drawn once with matplotlib (Agg) and only the cursor is painted per frame; the file is written
under a temporary name and renamed when complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fawam.data.viz import CHANNELS, FORCE_COLORS
from fawam.files import temp_sibling


def predicted_wrench(trace: dict, chunks: list) -> np.ndarray:
    """The active chunk's predicted wrench at each tick of the trace (NaN where no chunk, past its
    end, or a chunk without a prediction). # [ticks, 6]"""
    out = np.full((len(trace["t_s"]), 6), np.nan)
    for k, (cid, step) in enumerate(zip(trace["chunk_id"], trace["step"])):
        if 0 <= cid < len(chunks) and chunks[cid][1] is not None and 0 <= step < len(chunks[cid][1]):
            out[k] = chunks[cid][1][step]
    return out


def _plot_image(drawing: dict, width: int, height: int, title: str) -> tuple[np.ndarray, tuple]:
    """The static plot as [height, width, 3] uint8 and the plot columns and rows in pixels
    (x0, x1, y0, y1) the cursor spans."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    trace, dpi = drawing["trace"], 100
    t = trace["t_s"]
    measured, predicted = trace["wrench_filtered"], predicted_wrench(trace, drawing["chunks"])
    t1 = float(t[-1]) if len(t) else 1.0
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    left, right, top, bottom, gap = 48 / width, 1 - 10 / width, 1 - 16 / height, 20 / height, 10 / height
    h_f = (top - bottom - gap) * 0.68
    ax_f = fig.add_axes((left, top - h_f, right - left, h_f))
    ax_g = fig.add_axes((left, bottom, right - left, top - bottom - gap - h_f), sharex=ax_f)
    for c in range(3):
        ax_f.plot(t, measured[:, c], color=FORCE_COLORS[c], lw=1.0, label=f"{CHANNELS[c]} measured")
        ax_f.plot(t, predicted[:, c], color=FORCE_COLORS[c], lw=0.9, ls="--", label=f"{CHANNELS[c]} predicted")
    ax_f.set_ylabel("force (N)", fontsize=7)
    ax_f.legend(loc="upper left", fontsize=5.5, ncol=6, frameon=False, handlelength=1.6)
    ax_f.set_title(title, fontsize=7, pad=2)
    ax_f.tick_params(labelsize=6, pad=1, labelbottom=False)
    gates = np.array([(float(ts), float(g)) for ts, g in drawing["gates"]]).reshape(-1, 2)   # [calls, 2]
    ax_g.step(gates[:, 0], gates[:, 1], where="post", color="#9467bd", lw=1.0, label="gate")
    ax_g.axhline(drawing["tau"], color="k", ls=":", lw=0.8, label=f"tau {drawing['tau']:g}")
    ax_g.set_ylim(-0.05, 1.05)
    ax_g.set_xlim(0.0, max(t1, 1e-3))
    ax_g.set_ylabel("gate", fontsize=7)
    ax_g.tick_params(labelsize=6, pad=1)
    ax_g.legend(loc="upper left", fontsize=5.5, ncol=2, frameon=False)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    return img, (left * width, right * width, (1 - top) * height, (1 - bottom) * height)


def write_rollout_video(out_mp4: str | os.PathLike, drawing: dict, title: str = "", scale: int = 2,
                        crf: int = 23) -> Path:
    """mp4 (H.264 yuv420p, 30 Hz) of a rollout drawn by fawam.eval.rollout.TaskRunner.run(draw=True)."""
    import av

    frames = drawing["frames"]
    if not frames:
        raise ValueError("the rollout kept no camera frames (was the env rendering?)")
    cams = list(frames[0][1])
    views = [np.concatenate([imgs[c] for c in cams], axis=1) for _, imgs in frames]   # [H, n*W, 3] each
    Hv, Wv = views[0].shape[0] * scale, views[0].shape[1] * scale
    Wo, Hp = Wv + Wv % 2, 260
    plot, (x0, x1, y0, y1) = _plot_image(drawing, Wo, Hp, title)
    y0, y1 = int(round(y0)), int(round(y1))
    t1 = float(drawing["trace"]["t_s"][-1]) if len(drawing["trace"]["t_s"]) else 1.0
    Ho = Hv + Hp + (Hv + Hp) % 2
    canvas = np.zeros((Ho, Wo, 3), np.uint8)
    out_mp4 = Path(out_mp4)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(out_mp4)
    try:
        with av.open(str(tmp), "w", format="mp4") as out:
            stream = out.add_stream("libx264", rate=30)
            stream.width, stream.height, stream.pix_fmt = Wo, Ho, "yuv420p"
            stream.options = {"crf": str(crf), "preset": "veryfast"}
            stream.codec_context.thread_count = 1   # evaluation runs one worker per core
            for (t_s, _), view in zip(frames, views):
                canvas[:Hv, :Wv] = view.repeat(scale, axis=0).repeat(scale, axis=1)
                canvas[Hv:Hv + Hp] = plot
                x = int(round(x0 + (x1 - x0) * t_s / max(t1, 1e-9)))
                canvas[Hv + y0:Hv + y1, max(x - 1, 0):x + 1] = (0, 0, 0)
                for packet in stream.encode(av.VideoFrame.from_ndarray(canvas, format="rgb24")):
                    out.mux(packet)
            for packet in stream.encode():
                out.mux(packet)
        os.replace(tmp, out_mp4)
    finally:
        tmp.unlink(missing_ok=True)
    return out_mp4
