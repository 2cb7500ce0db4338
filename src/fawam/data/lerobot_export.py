"""`fawam export-lerobot --store S --out D`: an episode store as a LeRobot v3.0 dataset.

Every stream of every episode goes into the dataset (fawam.data.lerobot_format says where), so
`fawam import-lerobot` rebuilds the store sample for sample: numbers bit-exact, images exact too,
because the videos are re-encoded losslessly (libx264rgb, crf 0, like the store's own), one mp4
per camera per file with the episodes back to back. Statistics are LeRobot's: per episode (in
meta/episodes) and aggregated over episodes the way LeRobot aggregates them (meta/stats.json).
The output directory is written under a hidden temporary name and renamed when complete.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Literal

import numpy as np

from fawam.data import lerobot_format as fmt
from fawam.data.lerobot_card import dataset_card
from fawam.data.store import EpisodeStore, load_episode, read_meta
from fawam.data.windows import episode_suite_version

# info.json's robot_type by the suite version the episodes were simulated in
ROBOT_TYPES = {"v1": "fawam_sim_fr3", "v0": "fawam_sim_floating_tool"}
from fawam.files import atomic_dir, to_jsonable

# codec -> (pixel format, encoder options). libx264rgb crf 0 is the store's own lossless encoding;
# libx264 (yuv420p, crf 18) is what every player and LeRobot's `h264` option use: about 4x smaller,
# lossy at sharp colour edges (chroma subsampling; README gives the measured error).
CODECS = {"libx264rgb": ("rgb24", {"crf": "0", "preset": "ultrafast"}),
          "libx264": ("yuv420p", {"crf": "18", "preset": "veryfast"})}
DROP_META = ("files", "streams", "meta_sha256", "schema_version", "created_utc", "store_streams")  # rewritten on import


@dataclass
class ExportLerobotCommand:
    store: str = field(default="data/demos", metadata={"help": "episode store to export"})
    out: str = field(default="", metadata={"help": "dataset directory to write (must not exist)"})
    tasks: tuple[str, ...] | None = field(default=None, metadata={"help": "export these tasks only (default: all)"})
    robot_type: str | None = field(default=None, metadata={"help": "info.json's robot_type (default: the "
                                                                  "store's simulated robot, ROBOT_TYPES)"})
    data_files_size_mb: int = field(default=fmt.DATA_FILES_SIZE_MB, metadata={
        "help": "start a new data parquet file past this size"})
    video_files_size_mb: int = field(default=fmt.VIDEO_FILES_SIZE_MB, metadata={
        "help": "start a new mp4 file past this size"})
    video_codec: Literal["libx264rgb", "libx264"] = field(default="libx264rgb", metadata={
        "help": "libx264rgb: lossless RGB H.264 (exact round trip); libx264: yuv420p crf 18 (smaller, lossy)"})


def wrench_blocks(frame_t: np.ndarray, wrench_t: np.ndarray, wrench_hz: float, slots: int):
    """Which 120 Hz samples each frame row holds: (start, count) per frame, the samples measured in
    (t[k-1], t[k]] (the same rule as fawam.data.windows), and the index of the first sample after
    the last frame. Raises if a frame period holds more than `slots` samples."""
    tol = 0.25 / wrench_hz
    upto = np.searchsorted(wrench_t, frame_t + tol, side="right")
    start = np.concatenate([[0], upto[:-1]])
    count = upto - start
    if count.max(initial=0) > slots:
        raise ValueError(f"a frame period holds {int(count.max())} wrench samples, more than the "
                         f"{slots} a frame row has room for")
    return start, count, int(upto[-1])


def _block(values: np.ndarray, start: np.ndarray, count: np.ndarray, slots: int) -> np.ndarray:
    """[T, slots, ...]: frame k's samples right-aligned (newest last), zeros before them."""
    out = np.zeros((len(start), slots) + values.shape[1:], dtype=values.dtype)
    for k, (s, c) in enumerate(zip(start, count)):
        if c:
            out[k, slots - c:] = values[s:s + c]
    return out


class _Videos:
    """One lossless encoder per camera; a new file once the current one passes the size limit."""

    def __init__(self, root: Path, fps: int, limit_mb: int, codec: str):
        self.root, self.fps, self.limit_b, self.codec = root, fps, limit_mb * 1e6, codec
        self.open: dict[str, tuple] = {}          # key -> (container, stream, path, frames written)
        self.index: dict[str, int] = {}

    def _path(self, key: str, i: int) -> Path:
        return self.root / fmt.VIDEO_PATH.format(video_key=key, chunk_index=i // fmt.CHUNKS_SIZE,
                                                  file_index=i % fmt.CHUNKS_SIZE)

    def add(self, key: str, frames: np.ndarray) -> dict:
        import av

        if key in self.open and self.open[key][2].stat().st_size > self.limit_b:
            self._close(key)
            self.index[key] += 1
        if key not in self.open:
            i = self.index.setdefault(key, 0)
            path = self._path(key, i)
            path.parent.mkdir(parents=True, exist_ok=True)
            out = av.open(str(path), "w")
            pix_fmt, options = CODECS[self.codec]
            stream = out.add_stream(self.codec, rate=self.fps)
            stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], pix_fmt
            stream.time_base = Fraction(1, self.fps)
            stream.options = dict(options)
            self.open[key] = (out, stream, path, 0)
        out, stream, path, n0 = self.open[key]
        for j, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24").reformat(
                format=stream.pix_fmt)
            frame.pts, frame.time_base = n0 + j, Fraction(1, self.fps)
            for packet in stream.encode(frame):
                out.mux(packet)
        self.open[key] = (out, stream, path, n0 + len(frames))
        i = self.index[key]
        return {f"videos/{key}/chunk_index": i // fmt.CHUNKS_SIZE, f"videos/{key}/file_index": i % fmt.CHUNKS_SIZE,
                f"videos/{key}/from_timestamp": n0 / self.fps, f"videos/{key}/to_timestamp": (n0 + len(frames)) / self.fps}

    def _close(self, key: str) -> None:
        out, stream, _, _ = self.open.pop(key)
        for packet in stream.encode():
            out.mux(packet)
        out.close()

    def close(self) -> None:
        for key in list(self.open):
            self._close(key)


def _video_info(path: Path, fps: int) -> dict:
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": fps, "video.channels": 3,
                "has_audio": False}


def episode_rows(ep, e: int, first_index: int, task_index: int, fps: int) -> tuple[dict, dict, dict, dict]:
    """One episode's frame columns {key: [T, ...]}, its images {video key: [T, H, W, 3]}, the
    feature specs of both, and its own meta/episodes columns (without file positions and stats)."""
    if set(ep.streams) != {"frames", "wrench"}:
        raise ValueError(f"{ep.path}: stream groups {sorted(ep.streams)}; the export maps 'frames' and 'wrench' only")
    frames, wrench = ep.frames, ep.wrench
    fps_store, wrench_hz = ep.rate_hz("frames"), ep.rate_hz("wrench")
    slots = int(round(wrench_hz / fps_store))
    if abs(fps_store - fps) > 1e-9 or abs(slots * fps_store - wrench_hz) > 1e-6:
        raise ValueError(f"{ep.path}: frames at {fps_store} Hz and wrench at {wrench_hz} Hz; the export needs "
                         f"{fps} Hz frames and a whole number of wrench samples per frame")
    T = len(frames["t_s"])
    start, count, after = wrench_blocks(np.asarray(frames["t_s"]), np.asarray(wrench["t_s"]), wrench_hz, slots)
    cols = {"timestamp": (np.arange(T) / fps).astype(np.float32), "frame_index": np.arange(T, dtype=np.int64),
            "episode_index": np.full(T, e, np.int64), "index": first_index + np.arange(T, dtype=np.int64),
            "task_index": np.full(T, task_index, np.int64)}
    images = {}
    for name, arr in frames.items():
        key = fmt.frame_key(name)
        (images if key.startswith(fmt.IMAGE_PREFIX) else cols)[key] = arr
    for name, arr in wrench.items():
        cols[fmt.wrench_key(name)] = _block(np.asarray(arr), start, count, slots)
    cols[fmt.COUNT_KEY] = count.astype(np.int64)
    specs = {k: {"dtype": fmt.dtype_name(v.dtype), "shape": list(v.shape[1:]) or [1],
                 "names": fmt.feature_names(k, v.shape[1:])} for k, v in cols.items()}
    specs.update({k: {"dtype": "video", "shape": list(v.shape[1:]), "names": ["height", "width", "channels"]}
                  for k, v in images.items()})
    meta = {k: v for k, v in ep.meta.items() if k not in DROP_META}
    meta["store_streams"] = {g: {"rate_hz": ep.rate_hz(g), "names": list(a)} for g, a in ep.streams.items()}
    extra = {"fawam/task": ep.task, "seed": int(ep.meta.get("seed", ep.index)), "success": ep.success,
             "variation": json.dumps(to_jsonable(ep.meta.get("variation") or {}), sort_keys=True),
             fmt.META_COLUMN: json.dumps(to_jsonable(meta, nonfinite_as_null=True), sort_keys=True)}
    for name, arr in wrench.items():
        extra[fmt.AFTER_LAST_PREFIX + name] = np.asarray(arr)[after:].tolist()
    return cols, images, specs, extra


def export_lerobot(cmd: ExportLerobotCommand) -> dict:
    """Write the dataset; return a summary (episodes, frames, files, paths)."""
    store = EpisodeStore(cmd.store)
    if not store.root.is_dir():
        raise FileNotFoundError(f"episode store {store.root} does not exist")
    out = Path(cmd.out)
    if not cmd.out or out.exists():
        raise ValueError(f"--out {cmd.out!r}: give a directory that does not exist yet")
    paths = [p for t in (cmd.tasks or store.tasks()) for p in store.episodes(t)]
    if not paths:
        raise ValueError(f"{store.root}: no episodes to export")
    fps = int(round(read_meta(paths[0])["streams"]["frames"]["rate_hz"]))
    with atomic_dir(out, replace=False) as tmp:
        summary = _write(tmp, paths, fps, cmd)
    return {**summary, "out": str(out)}


def _write(root: Path, paths: list, fps: int, cmd: ExportLerobotCommand) -> dict:
    instructions: list[str] = []
    features: dict | None = None
    episodes, ep_stats, data_buf = [], [], []
    data_file, data_bytes, total = 0, 0, 0
    videos = _Videos(root, fps, cmd.video_files_size_mb, cmd.video_codec)

    def flush():
        if data_buf:
            cols = {k: np.concatenate([b[k] for b in data_buf]) for k in data_buf[0]}
            fmt.write_parquet(root / fmt.DATA_PATH.format(chunk_index=data_file // fmt.CHUNKS_SIZE,
                                                          file_index=data_file % fmt.CHUNKS_SIZE),
                              {k: fmt.arrow_column(v) for k, v in cols.items()})
            data_buf.clear()

    try:
        for e, path in enumerate(paths):
            ep = load_episode(path)
            instruction = str(ep.meta.get("instruction", ep.task.replace("_", " ")))
            if instruction not in instructions:
                instructions.append(instruction)
            cols, images, specs, extra = episode_rows(ep, e, total, instructions.index(instruction), fps)
            if features is None:
                features = specs
            elif specs != features:
                raise ValueError(f"{path}: its streams {sorted(specs)} or their shapes differ from the first "
                                 f"episode's {sorted(features)}; export such stores separately")
            if data_buf and data_bytes > cmd.data_files_size_mb * 1e6:
                flush()
                data_file, data_bytes = data_file + 1, 0
            data_buf.append(cols)
            data_bytes += sum(v.nbytes for v in cols.values())
            row = {"episode_index": e, "tasks": [instruction], "length": len(cols["index"]),
                   "data/chunk_index": data_file // fmt.CHUNKS_SIZE, "data/file_index": data_file % fmt.CHUNKS_SIZE,
                   "dataset_from_index": total, "dataset_to_index": total + len(cols["index"])}
            for key, arr in images.items():
                row.update(videos.add(key, arr))
            stats = {k: fmt.feature_stats(v) for k, v in cols.items()}
            stats.update({k: fmt.feature_stats(v, image=True) for k, v in images.items()})
            ep_stats.append(stats)
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            row.update({f"stats/{k}/{s}": np.asarray(v).tolist() for k, d in stats.items() for s, v in d.items()})
            row.update(extra)
            episodes.append(row)
            total += len(cols["index"])
        flush()
    finally:
        videos.close()
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]
    for key in video_keys:
        features[key]["info"] = _video_info(root / fmt.VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0), fps)
    fmt.write_parquet(root / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0),
                      {k: [r[k] for r in episodes] for k in episodes[0]})
    fmt.write_tasks(root / fmt.TASKS_PATH, instructions)
    stats = {k: fmt.aggregate_stats([s[k] for s in ep_stats]) for k in features}
    (root / fmt.STATS_PATH).write_text(json.dumps(fmt.stats_json(stats), indent=1))
    robot_type = cmd.robot_type or ROBOT_TYPES.get(episode_suite_version(read_meta(paths[0])), "unknown")
    info = {"codebase_version": fmt.CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": len(episodes), "total_frames": total, "total_tasks": len(instructions),
            "chunks_size": fmt.CHUNKS_SIZE, "data_files_size_in_mb": cmd.data_files_size_mb,
            "video_files_size_in_mb": cmd.video_files_size_mb, "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"}, "data_path": fmt.DATA_PATH,
            "video_path": fmt.VIDEO_PATH if video_keys else None, "features": features}
    (root / fmt.INFO_PATH).write_text(json.dumps(info, indent=1))
    (root / fmt.CARD_PATH).write_text(dataset_card(info, instructions, paths, cmd.video_codec))
    return {"episodes": len(episodes), "frames": total, "tasks": len(instructions), "data_files": data_file + 1,
            "video_keys": video_keys}
