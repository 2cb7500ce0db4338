"""`fawam import-lerobot D --out STORE --wrench-key K`: a LeRobot v3.0 dataset into an episode store.

A dataset written by `fawam export-lerobot` comes back stream for stream (the frame blocks of the
120 Hz wrench, their counts and times, the samples after the last frame and each episode's
meta.json are all in it). Any other v3.0 dataset needs a force/torque feature, `--wrench-key`:

- `[S, 6]`, S samples per frame (S x fps Hz): taken as the S newest samples up to the frame's time;
- `[6]` at the frame rate: each reading is held for the frame period and repeated to 120 Hz
  (4 samples at t, t + 1/120, ..., a zero-order hold: the store's 120 Hz stream then carries no
  information the 30 Hz one lacked, and the model's window sees a staircase).

Such a reading is stored as `raw`; `filtered` is the project's causal 10 Hz Butterworth of it
after subtracting the mean of the first `--tare-samples` samples (none by default: only the
dataset's author knows whether its start is free air), or the reading itself with `--no-filter`
when it is filtered already. The wrench must be in the sensor frame as the environment-on-tool
wrench (fawam's convention, see the exported card) for a model trained on both to agree. Images
keep the dataset's size: `fawam train` refuses episodes whose images are not its preset's (96 x 128,
H x W, for tiny and small), so resize other videos before importing them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fawam.data import lerobot_format as fmt
from fawam.data.lerobot_export import DROP_META
from fawam.data.store import EpisodeCorruptError, EpisodeExistsError, EpisodeStore, read_meta, write_episode
from fawam.signal import WrenchFilter
from fawam.suite import TASK_NAMES, WRENCH_HZ

PROPRIO_DIM, POSE_DIM = 12, 6                # what fawam's models read


@dataclass
class ImportLerobotCommand:
    dataset: str = field(default="", metadata={"help": "LeRobot v3.0 dataset directory (local)"})
    out: str = field(default="data/imported", metadata={"help": "episode store to write into"})
    wrench_key: str = field(default="observation.wrench", metadata={
        "help": "force/torque feature: [6] per frame (held to 120 Hz) or [S, 6] samples per frame"})
    state_key: tuple[str, ...] = field(default=("observation.state",), metadata={
        "help": "feature(s) concatenated into the 12-D proprio (pose, rates)"})
    action_key: str = field(default="action", metadata={"help": "the 6-D target pose feature"})
    image_keys: tuple[str, ...] | None = field(default=None, metadata={"action": "extend", "help":
        "video features to import, KEY or KEY=CAMERA, repeatable; one KEY may fill several cameras, a camera "
        "takes one KEY (default: all, camera = the key's last part)"})
    task: str | None = field(default=None, metadata={
        "help": "fawam task name for episodes that do not name one (a dataset not written by fawam)"})
    tare_samples: int = field(default=0, metadata={"help": "foreign wrench: tare by the mean of the first N samples"})
    filter: bool = field(default=True, metadata={"help": "foreign wrench: low-pass it into 'filtered'"})


def _cameras(cmd: ImportLerobotCommand, info: dict) -> dict[str, str]:
    """camera -> the video feature it is read from."""
    keys = cmd.image_keys or tuple(k for k, f in info["features"].items() if f["dtype"] == "video")
    out = {}
    for item in keys:
        key, _, cam = item.partition("=")
        if key not in info["features"] or info["features"][key]["dtype"] != "video":
            raise ValueError(f"--image-keys: {key!r} is not a video feature of the dataset")
        cam = cam or key.rsplit(".", 1)[-1]
        if cam in out:
            raise ValueError(f"--image-keys: camera {cam!r} twice, from {out[cam]!r} and {key!r}; "
                             "name each camera once (KEY=CAMERA)")
        out[cam] = key
    return out


def read_video_span(path: Path, from_s: float, n: int, fps: int) -> np.ndarray:
    """The n frames from time `from_s` of an mp4 holding several episodes back to back."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        if from_s > 0:
            c.seek(int(from_s / s.time_base), stream=s, backward=True, any_frame=False)
        out = []
        for f in c.decode(s):
            if f.time is not None and f.time < from_s - 0.5 / fps:
                continue
            out.append(f.to_ndarray(format="rgb24"))
            if len(out) == n:
                break
    if len(out) != n:
        raise ValueError(f"{path}: {len(out)} frames from {from_s:.4f} s, the episode has {n}")
    return np.stack(out)


def _wrench_ours(cols: dict, row: dict) -> dict:
    """Our export: the valid slots of every frame block, then the samples after the last frame."""
    count = cols[fmt.COUNT_KEY].reshape(-1)
    out = {}
    for name in [c[len(fmt.AFTER_LAST_PREFIX):] for c in row if c.startswith(fmt.AFTER_LAST_PREFIX)]:
        block = cols[fmt.wrench_key(name)]
        slots = block.shape[1]
        parts = [block[k, slots - c:] for k, c in enumerate(count) if c] + \
                [np.asarray(row[fmt.AFTER_LAST_PREFIX + name], dtype=block.dtype).reshape(-1, *block.shape[2:])]
        out[name] = np.concatenate(parts)
    return out


def _wrench_foreign(values: np.ndarray, t: np.ndarray, fps: int, cmd: ImportLerobotCommand) -> tuple[dict, float, str]:
    if values.ndim == 2 and values.shape[1] == 6:                      # one reading per frame: hold it
        hold = int(round(WRENCH_HZ / fps))
        raw = np.repeat(values, hold, axis=0)
        t_w = (t[:, None] + np.arange(hold)[None, :] / WRENCH_HZ).reshape(-1)
        rate, how = WRENCH_HZ, f"[6] at {fps} Hz held for the frame period, repeated to {WRENCH_HZ:g} Hz"
    elif values.ndim == 3 and values.shape[2] == 6:                    # S samples per frame, newest last
        S = values.shape[1]
        rate = float(S * fps)
        raw = values.reshape(-1, 6)
        t_w = (t[:, None] - (S - 1 - np.arange(S))[None, :] / rate).reshape(-1)
        how = f"[{S}, 6] per frame, the {S} newest samples up to the frame's time ({rate:g} Hz)"
    else:
        raise ValueError(f"--wrench-key {cmd.wrench_key!r} has shape {list(values.shape[1:])}; it must be [6] or [S, 6]")
    raw = raw.astype(np.float64)
    offset = raw[:cmd.tare_samples].mean(0) if cmd.tare_samples > 0 else np.zeros(6)
    filtered = WrenchFilter(fs_hz=rate)(raw - offset) if cmd.filter else raw - offset
    return {"t_s": t_w, "raw": raw, "filtered": filtered}, rate, how


def import_lerobot(cmd: ImportLerobotCommand) -> dict:
    """Write every episode of the dataset into the store `cmd.out`; refuses before writing anything
    when the mapping cannot give fawam's streams (missing keys, wrong sizes, an unknown task) or
    the store holds episodes imported from this dataset already (a second import appends nothing)."""
    import pyarrow as pa

    root = Path(cmd.dataset)
    if not (root / fmt.INFO_PATH).is_file():
        raise FileNotFoundError(f"{root}: no {fmt.INFO_PATH} (not a LeRobot dataset)")
    info = json.loads((root / fmt.INFO_PATH).read_text())
    if info.get("codebase_version") != fmt.CODEBASE_VERSION:
        raise ValueError(f"{root}: codebase_version {info.get('codebase_version')!r}; this reader takes "
                         f"{fmt.CODEBASE_VERSION} (convert it with LeRobot's convert_dataset_v21_to_v30)")
    feats = info["features"]
    for key in (cmd.wrench_key, cmd.action_key, *cmd.state_key):
        if key not in feats:
            raise ValueError(f"{root}: no feature {key!r}; it has {sorted(feats)}")
    state_dim = sum(int(np.prod(feats[k]["shape"])) for k in cmd.state_key)
    if state_dim != PROPRIO_DIM or int(np.prod(feats[cmd.action_key]["shape"])) != POSE_DIM:
        raise ValueError(f"--state-key {list(cmd.state_key)} gives {state_dim} values and --action-key "
                         f"{cmd.action_key!r} {feats[cmd.action_key]['shape']}; fawam's proprio is {PROPRIO_DIM} "
                         f"(wrist pose + rates) and its action the {POSE_DIM}-D target pose")
    if cmd.task is not None and cmd.task not in TASK_NAMES:
        raise ValueError(f"--task {cmd.task!r} is not one of fawam's tasks {list(TASK_NAMES)}")
    cameras = _cameras(cmd, info)
    tasks = fmt.read_tasks(root / fmt.TASKS_PATH)
    episodes = fmt.read_parquet_dir(root / "meta/episodes").to_pylist()
    data = fmt.read_parquet_dir(root / "data")
    ep_col = data.column("episode_index").to_numpy()
    written, per_task = [], {}
    try:
        _refuse_imported(cmd.out, root, [int(row["episode_index"]) for row in episodes])
        for row in episodes:
            e = int(row["episode_index"])
            rows = data.filter(pa.array(ep_col == e))
            order = np.argsort(rows.column("frame_index").to_numpy(), kind="stable")
            cols = {k: fmt.column_array(rows, k, tuple(f["shape"]), f["dtype"])[order] for k, f in feats.items()
                    if f["dtype"] not in ("video", "image", "string") and k in rows.column_names}
            written.append(write_episode(cmd.out, _episode(cmd, root, info, row, cols, cameras, tasks, per_task)))
    except EpisodeExistsError as err:
        raise ValueError(f"{err}; import into a store that does not hold these episodes yet") from err
    return {"episodes": len(written), "out": cmd.out, "cameras": sorted(cameras)}


def _refuse_imported(out: str, root: Path, indices: list[int]) -> None:
    """EpisodeExistsError if the store holds an episode imported from this dataset before (its
    meta.json's `imported_from`): our export's episodes keep their indices and would collide
    anyway, a foreign dataset's are numbered after the store's, so they are known by their source."""
    source, held = str(root.resolve()), {}
    for path in EpisodeStore(out).episodes():
        try:
            origin = read_meta(path).get("imported_from") or {}
        except EpisodeCorruptError:
            continue
        if origin.get("lerobot_dataset") == source:
            held[int(origin["episode_index"])] = path
    again = sorted(set(held) & set(indices))
    if again:
        shown = f"{again[:8]}{f' and {len(again) - 8} more' if len(again) > 8 else ''}"
        raise EpisodeExistsError(f"{out} already holds episodes {shown} of {source} (imported before, e.g. as "
                                 f"{held[again[0]]})")


def _episode_video(root: Path, info: dict, row: dict, key: str, T: int) -> np.ndarray:
    """The T frames of video feature `key` of the episode `row`."""
    i = row[f"videos/{key}/chunk_index"] * info["chunks_size"] + row[f"videos/{key}/file_index"]
    path = root / info["video_path"].format(video_key=key, chunk_index=i // info["chunks_size"],
                                            file_index=i % info["chunks_size"])
    return read_video_span(path, float(row[f"videos/{key}/from_timestamp"]), T, int(info["fps"]))


def _episode(cmd, root: Path, info: dict, row: dict, cols: dict, cameras: dict, tasks: dict, per_task: dict) -> dict:
    fps, feats = int(info["fps"]), info["features"]
    ours = fmt.META_COLUMN in row and fmt.COUNT_KEY in cols
    T = len(cols["frame_index"])
    frames = {"t_s": cols["fawam.t_s"].reshape(-1) if "fawam.t_s" in cols else cols["timestamp"].astype(np.float64).reshape(-1)}
    frames["proprio"] = np.concatenate([cols[k].reshape(T, -1) for k in cmd.state_key], axis=1)
    frames["action"] = cols[cmd.action_key].reshape(T, -1)
    videos = {}
    for cam, key in cameras.items():
        if key not in videos:                                   # one video may fill several cameras
            videos[key] = _episode_video(root, info, row, key, T)
        frames[f"image.{cam}"] = videos[key]
    instruction = tasks[int(cols["task_index"][0])]
    if ours:
        full = json.loads(row[fmt.META_COLUMN])
        meta = {k: v for k, v in full.items() if k not in DROP_META}
        for k, v in cols.items():
            name = k[len("fawam."):]
            if k.startswith("fawam.") and not k.startswith("fawam.wrench.") and name != "t_s":
                frames[name] = v.reshape(T) if list(feats[k]["shape"]) == [1] else v
        wrench = _wrench_ours(cols, row)
        store = full["store_streams"]                               # rates and order of the store's streams
        rates = {g: float(v["rate_hz"]) for g, v in store.items()}
        first = store["frames"]["names"]
        frames = {k: frames[k] for k in [n for n in first if n in frames] + [n for n in frames if n not in first]}
    else:
        task = row.get("fawam/task") or cmd.task
        if not task:
            raise ValueError("the dataset names no fawam task per episode; give --task")
        if task not in per_task:                       # after the store's own episodes of the task
            per_task[task] = max(EpisodeStore(cmd.out).completed_indices(task), default=-1)
        index = per_task[task] = per_task[task] + 1
        wrench, rate, how = _wrench_foreign(cols[cmd.wrench_key], frames["t_s"], fps, cmd)
        rates = {"wrench": rate, "frames": float(fps)}
        meta = {"task": task, "episode_index": index, "seed": int(row.get("seed", row["episode_index"])),
                "success": bool(row.get("success", True)), "instruction": instruction, "kind": "demonstration",
                "num_frames": T, "num_wrench": len(wrench["t_s"]), "rates_hz": rates,
                "cameras": list(cameras), "wrench_import": {
                    "key": cmd.wrench_key, "how": how, "tare_samples": cmd.tare_samples, "filtered": cmd.filter}}
    meta["imported_from"] = {"lerobot_dataset": str(root.resolve()), "episode_index": int(row["episode_index"])}
    return {"meta": meta, "rates_hz": rates, "streams": {"wrench": wrench, "frames": frames}}
