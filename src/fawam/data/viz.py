"""Look at an episode: a video of the camera views over a wrench trace, and a PNG of the wrench.

    render_episode_video(episode_dir, "ep.mp4")   views side by side, Fx/Fy/Fz under them, moving cursor
    plot_episode(episode_dir, "ep.png")           6 wrench channels (raw faint, filtered bold), contact

The trace is drawn once with matplotlib (Agg) and a cursor column is painted per frame, so a
video costs little more than encoding it. Each output is written under a temporary name and
renamed when complete: a failure leaves neither a partial file nor a directory made for it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from fawam.data.store import Episode, load_episode
from fawam.files import temp_sibling
from fawam.suite import CONTACT_THRESHOLD_N

FORCE_COLORS = ("#d62728", "#2ca02c", "#1f77b4")   # Fx, Fy, Fz
CHANNELS = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
UNITS = ("N", "N", "N", "Nm", "Nm", "Nm")


def _episode(ep_or_path) -> Episode:
    return ep_or_path if isinstance(ep_or_path, Episode) else load_episode(ep_or_path)


def _outcome(meta: dict) -> tuple[str, str]:
    head = f"{meta.get('task', '?')} episode {meta.get('episode_index', '?')} (seed {meta.get('seed', '?')})"
    if meta.get("success"):
        return f"{head}: SUCCESS in {meta.get('duration_s', float('nan')):.2f} s", "#1a7f37"
    reason = meta.get("failure_reason") or "unknown"
    return f"{head}: FAILED ({reason}) at {meta.get('duration_s', float('nan')):.2f} s", "#b42318"


@contextmanager
def _written_atomically(path: Path):
    """Yield a temporary name beside `path` (the writer names the format: the name has no suffix)
    and rename it to `path` once written; on any error, remove it and the directories made for it."""
    made = [d for d in (path.parent, *path.parent.parents) if not d.exists()]   # deepest first
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        for d in made:
            try:
                d.rmdir()
            except OSError:                  # another writer's file is in it: leave it
                break
        raise


def _in_contact(ep: Episode) -> np.ndarray:
    return ep.wrench["contact_force_n"] > float(ep.meta.get("contact_threshold_n", CONTACT_THRESHOLD_N))


def _perturbation_t(meta: dict) -> float | None:
    p = meta.get("perturbation")
    sim = meta.get("sim_config") or {}
    if p and "t_s" in p and sim.get("perturbation", True):
        return float(p["t_s"])
    return None


# ---- video ---------------------------------------------------------------------------------------

def _trace_image(ep: Episode, width: int, height: int, t0: float, t1: float) -> tuple[np.ndarray, tuple]:
    """The static Fx/Fy/Fz trace as [height, width, 3] uint8 and the axes box in pixels
    (x0, x1, y0, y1), so that time t sits at column x0 + (x1 - x0) * (t - t0) / (t1 - t0)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    left, bottom, w, h = 48 / width, 22 / height, 1 - 56 / width, 1 - 36 / height
    ax = fig.add_axes((left, bottom, w, h))
    t, f = ep.wrench["t_s"], ep.wrench["filtered"]
    for c in range(3):
        ax.plot(t, f[:, c], color=FORCE_COLORS[c], lw=1.0, label=CHANNELS[c])
    ax.fill_between(t, 0, 1, where=_in_contact(ep), transform=ax.get_xaxis_transform(), color="0.5",
                    alpha=0.15, lw=0, label="contact")
    if (tp := _perturbation_t(ep.meta)) is not None:
        ax.axvline(tp, color="k", ls="--", lw=0.8)
    ax.set_xlim(t0, t1)
    ax.tick_params(labelsize=7, pad=1)
    ax.set_ylabel("filtered force (N)", fontsize=7)
    ax.legend(loc="upper left", fontsize=6, ncol=4, frameon=False, handlelength=1.2)
    title, color = _outcome(ep.meta)
    ax.set_title(title, fontsize=7, color=color, pad=2)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    box = (left * width, (left + w) * width, (1 - bottom - h) * height, (1 - bottom) * height)
    return img, box


def render_episode_video(episode, out_mp4: str | os.PathLike, scale: int = 2, crf: int = 23,
                         cameras: list[str] | None = None) -> Path:
    """mp4 (H.264 yuv420p, the episode's frame rate) of the camera views side by side with the
    filtered force trace under them and a cursor at each frame's time. Returns the path."""
    import av

    ep = _episode(episode)
    imgs = ep.images()
    cams = cameras or [c for c in ep.meta.get("cameras", imgs) if c in imgs]
    if not cams:
        raise ValueError(f"episode {ep.path} has no image streams to render")
    views = np.concatenate([imgs[c] for c in cams], axis=2)  # [T, H, n*W, 3]
    if scale > 1:
        views = views.repeat(scale, axis=1).repeat(scale, axis=2)
    T, Hv, Wv, _ = views.shape
    Wo, Ht = Wv + Wv % 2, max(120, (Hv + 1) // 2 * 2)
    t_frames = ep.frames["t_s"]
    dt = 1.0 / ep.rate_hz("frames")
    t0, t1 = float(t_frames[0]), float(max(t_frames[-1] + dt, ep.wrench["t_s"][-1] if len(ep.wrench["t_s"]) else 0))
    trace, (x0, x1, y0, y1) = _trace_image(ep, Wo, Ht, t0, t1)
    y0, y1 = int(round(y0)), int(round(y1))
    Ho = Hv + Ht + (Hv + Ht) % 2
    canvas = np.zeros((Ho, Wo, 3), np.uint8)
    out_mp4 = Path(out_mp4)
    with _written_atomically(out_mp4) as tmp, av.open(str(tmp), "w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=int(round(ep.rate_hz("frames"))))
        stream.width, stream.height, stream.pix_fmt = Wo, Ho, "yuv420p"
        stream.options = {"crf": str(crf), "preset": "veryfast"}
        for k in range(T):
            canvas[:Hv, :Wv] = views[k]
            canvas[Hv:Hv + Ht] = trace
            x = int(round(x0 + (x1 - x0) * (t_frames[k] - t0) / max(t1 - t0, 1e-9)))
            canvas[Hv + y0:Hv + y1, max(x - 1, 0):x + 1] = (0, 0, 0)
            for packet in stream.encode(av.VideoFrame.from_ndarray(canvas, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return out_mp4


# ---- plot ----------------------------------------------------------------------------------------

def plot_episode(episode, out_png: str | os.PathLike) -> Path:
    """PNG of the six wrench channels (raw tared faint, filtered bold) and the contact state
    (privileged contact force, in-contact shading, task progress), titled with the outcome."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ep = episode if isinstance(episode, Episode) else load_episode(episode, images=False)
    w, meta = ep.wrench, ep.meta
    t = w["t_s"]
    raw = w["raw"] - np.asarray(meta.get("wrench_tare_offset", np.zeros(6)))  # raw is untared: compare like with like
    contact = _in_contact(ep)
    tp = _perturbation_t(meta)

    fig = Figure(figsize=(11, 8.5), dpi=110)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(4, 2, height_ratios=(1, 1, 1, 1.1), hspace=0.35, wspace=0.25)
    axes = []
    for c in range(6):
        ax = fig.add_subplot(gs[c % 3, c // 3], sharex=axes[0] if axes else None)
        ax.plot(t, raw[:, c], color="0.55", lw=0.5, alpha=0.6, label="raw (tared)")
        ax.plot(t, w["filtered"][:, c], color=FORCE_COLORS[c % 3], lw=1.6, label="filtered")
        ax.set_ylabel(f"{CHANNELS[c]} ({UNITS[c]})")
        axes.append(ax)
    fig.legend(handles=axes[0].lines, labels=["raw (tared)", "filtered"], loc="upper right", fontsize=8,
               frameon=False, ncol=2, bbox_to_anchor=(0.9, 0.93))
    axc = fig.add_subplot(gs[3, :], sharex=axes[0])
    axc.plot(t, w["contact_force_n"], color="k", lw=1.2, label="contact normal force (privileged)")
    axc.axhline(float(meta.get("contact_threshold_n", CONTACT_THRESHOLD_N)), color="0.4", ls=":", lw=0.8)
    axc.set_ylabel("contact (N)")
    axc.set_xlabel("time (s)")
    if "progress" in ep.frames:
        axp = axc.twinx()
        axp.plot(ep.frames["t_s"], ep.frames["progress"], color="#9467bd", lw=1.0, label="task progress")
        axp.set_ylim(-0.02, 1.05)
        axp.set_ylabel("progress", color="#9467bd")
        axp.legend(loc="lower right", fontsize=7, frameon=False)
    axc.legend(loc="upper left", fontsize=7, frameon=False)
    for ax in axes + [axc]:
        ax.fill_between(t, 0, 1, where=contact, transform=ax.get_xaxis_transform(), color="#ff7f0e",
                        alpha=0.12, lw=0)
        if tp is not None:
            ax.axvline(tp, color="k", ls="--", lw=0.8)
        ax.grid(alpha=0.25, lw=0.5)
    if len(t):
        axc.set_xlim(float(t[0]) - 1.0 / 120, float(t[-1]))
    title, color = _outcome(meta)
    sub = "wrist-frame wrench, 120 Hz; shaded: in contact" + ("; dashed: perturbation" if tp is not None else "")
    fig.suptitle(f"{title}\n{sub}", color=color, fontsize=11)
    out_png = Path(out_png)
    with _written_atomically(out_png) as tmp:
        fig.savefig(tmp, format=out_png.suffix.lstrip(".") or "png")
    return out_png
