"""Image streams on disk: lossless RGB H.264 (libx264rgb, crf 0, preset ultrafast).

Measured on a recorded Erase Whiteboard episode (128x96, 3 cameras, 237 frames) it took 0.40 MB
and ~50 ms to encode, against 2.2 MB and ~300 ms for np.savez_compressed and 26 MB raw; lossy
yuv420p crf 18 was 0.09 MB but moved thin ink edges by up to 170 grey levels (chroma
subsampling), which is not a trade worth making at 0.4 MB. Lossless also makes the round trip exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIDEO_CODEC = "libx264rgb"
VIDEO_FORMAT = "mp4/libx264rgb-crf0"   # lossless RGB; any H.264 decoder with 4:4:4 support reads it


def is_video_stream(arr: np.ndarray) -> bool:
    """uint8 [T, H, W, 3] arrays are stored as video, everything else as .npy."""
    return arr.dtype == np.uint8 and arr.ndim == 4 and arr.shape[-1] == 3


def write_video(path: Path, frames: np.ndarray, fps: float) -> None:
    import av

    T, H, W, _ = frames.shape
    with av.open(str(path), "w") as out:
        stream = out.add_stream(VIDEO_CODEC, rate=int(round(fps)))
        stream.width, stream.height, stream.pix_fmt = W, H, "rgb24"
        # crf 0 with libx264rgb is exactly lossless; ultrafast measured 4x cheaper than veryfast
        # for ~30% more bytes, and bytes are far inside the budget.
        stream.options = {"crf": "0", "preset": "ultrafast"}
        stream.codec_context.thread_count = 1  # collection runs one worker per core
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def read_video(path: Path) -> np.ndarray:
    import av

    with av.open(str(path)) as inp:
        frames = [f.to_ndarray(format="rgb24") for f in inp.decode(video=0)]
    if not frames:
        raise ValueError("no decodable frames")
    return np.stack(frames)
