"""The LeRobot v3.0 dataset layout, as LeRobot's own `LeRobotDataset` reads it, and how our streams map onto it.

    meta/info.json                                  codebase_version "v3.0", fps, features {key: {dtype,
                                                    shape, names}}, path templates, chunk and file sizes
    meta/stats.json                                 min / max / mean / std / count / q01..q99 per feature
    meta/tasks.parquet                              the instructions (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet        one row per episode: length, tasks, where its rows and
                                                    video frames are, per-episode stats, our metadata
    data/chunk-000/file-000.parquet                 one row per 30 Hz frame
    videos/<video key>/chunk-000/file-000.mp4       one video per camera per file, episodes back to back

The 120 Hz wrench group becomes [S, ...] features of the 30 Hz frame rows (S = 4 samples per frame):
row k holds the samples measured in (t[k-1], t[k]], the newest last, i.e. what the observation of
frame k added to the wrench history (`fawam.wrench.count` of them; earlier slots are zero).
Only what a policy may consume is under `observation.`: LeRobot's policies take every
`observation.*` feature as an input, so sample times and counts live under `fawam.`.
The samples measured after the last frame (during its action) belong to no observation: they go
to the episode's row of meta/episodes (`fawam/wrench_after_last/<stream>`), so the 120 Hz streams
rebuild sample for sample (fawam.data.lerobot_import).

Only pyarrow is needed: parquet files are written and read with it, the tasks table carries the
pandas metadata that makes `pandas.read_parquet` give LeRobot its instruction index.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000                      # files per chunk directory (LeRobot's default)
DATA_FILES_SIZE_MB = 100                # a new data / video file starts past these sizes
VIDEO_FILES_SIZE_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
CARD_PATH = "README.md"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

DEFAULT_FEATURES = {k: {"dtype": d, "shape": [1], "names": None} for k, d in (
    ("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"),
    ("task_index", "int64"))}

POSE_NAMES = ["x", "y", "z", "rx", "ry", "rz"]                     # m, rad (XYZ hinge angles)
STATE_NAMES = POSE_NAMES + ["vx", "vy", "vz", "vrx", "vry", "vrz"]  # m/s, rad/s
WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]                 # N, N m

# Store stream -> feature key. Streams not named here keep their name under "fawam.".
FRAME_KEYS = {"proprio": "observation.state", "action": "action", "t_s": "fawam.t_s"}
WRENCH_KEYS = {"filtered": "observation.wrench", "raw": "observation.wrench_raw", "t_s": "fawam.wrench.t_s"}
COUNT_KEY = "fawam.wrench.count"         # samples a frame row holds
IMAGE_PREFIX = "observation.images."
AFTER_LAST_PREFIX = "fawam/wrench_after_last/"
META_COLUMN = "fawam/meta"               # the episode's meta.json (JSON), for an exact round trip


def frame_key(name: str) -> str:
    if name.startswith("image."):
        return IMAGE_PREFIX + name.split(".", 1)[1]
    return FRAME_KEYS.get(name, f"fawam.{name}")


def wrench_key(name: str) -> str:
    return WRENCH_KEYS.get(name, f"fawam.wrench.{name}")


def feature_names(key: str, shape: tuple) -> list | None:
    """Names LeRobot shows for a feature: per component of a vector, per axis of a sample block."""
    if key == "observation.state" and list(shape) == [12]:
        return list(STATE_NAMES)
    if key == "action" and list(shape) == [6]:
        return list(POSE_NAMES)
    if key.startswith("observation.wrench") and len(shape) == 2 and shape[1] == 6:
        return {"samples": [f"t-{shape[0] - 1 - i}" if i < shape[0] - 1 else "t" for i in range(shape[0])],
                "axes": list(WRENCH_NAMES)}
    if len(shape) == 1 and shape[0] > 1:
        return [f"{key.rsplit('.', 1)[-1]}_{i}" for i in range(shape[0])]
    return None


def dtype_name(dtype: np.dtype) -> str:
    return "bool" if np.dtype(dtype) == np.bool_ else np.dtype(dtype).name


# ---- parquet --------------------------------------------------------------------------------------

def arrow_column(values: np.ndarray):
    """[N] -> a plain column, [N, D] -> fixed-size lists, [N, A, B] -> lists of lists (LeRobot's
    Array2D storage); `datasets` casts them to the features of info.json."""
    import pyarrow as pa

    values = np.ascontiguousarray(values)
    if values.ndim == 1:
        return pa.array(values)
    if values.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
    return pa.array(values.tolist())


def column_array(table, key: str, shape: tuple, dtype: str) -> np.ndarray:
    """A column back as a numpy array [N, *shape] of the feature's dtype."""
    col = table.column(key).combine_chunks()
    if list(shape) == [1]:
        return col.to_numpy(zero_copy_only=False).astype(dtype)
    return np.asarray(col.to_pylist(), dtype=dtype).reshape(len(col), *shape)


def write_parquet(path: Path, columns: dict, metadata: dict | None = None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: v if isinstance(v, (pa.Array, pa.ChunkedArray)) else pa.array(v) for k, v in columns.items()})
    if metadata:
        table = table.replace_schema_metadata({k: json.dumps(v) for k, v in metadata.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def write_tasks(path: Path, instructions: list[str]) -> None:
    """meta/tasks.parquet as pandas writes a frame indexed by the instruction (what LeRobot loads)."""
    pandas_meta = {"index_columns": ["__index_level_0__"],
                   "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                       "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow"}, "pandas_version": "2.2.0"}
    write_parquet(path, {"task_index": np.arange(len(instructions), dtype=np.int64),
                         "__index_level_0__": list(instructions)}, {"pandas": pandas_meta})


def read_tasks(path: Path) -> dict[int, str]:
    """task_index -> instruction, from a tasks.parquet written by LeRobot (pandas index) or by us."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    names = [n for n in table.column_names if n != "task_index"]
    text = "task" if "task" in names else names[0]
    return dict(zip(table.column("task_index").to_pylist(), table.column(text).to_pylist()))


def read_parquet_dir(directory: Path):
    """Every chunk-*/file-*.parquet under `directory`, in order, as one table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    paths = sorted(directory.glob("chunk-*/file-*.parquet"))
    if not paths:
        raise FileNotFoundError(f"{directory}: no chunk-*/file-*.parquet files")
    return pa.concat_tables([pq.read_table(p) for p in paths], promote_options="permissive")


# ---- statistics ------------------------------------------------------------------------------------

def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, np.ndarray]:
    """LeRobot's per-feature statistics: over frames (and over the leading axes of a block feature,
    as LeRobot reduces an [S, 6] feature to [6]); images per channel, scaled to [0, 1], shaped
    [3, 1, 1]. Quantiles are exact here (LeRobot estimates them from histograms)."""
    n = len(values)
    if image:                                            # [N, H, W, 3] uint8
        out = _uint8_stats(values.reshape(-1, 3))
        out = {k: (v / 255.0).reshape(3, 1, 1) for k, v in out.items()}
    else:
        flat = np.asarray(values, dtype=np.float64)
        flat = flat.reshape(n * int(np.prod(values.shape[1:-1] or [1])), -1) if flat.ndim > 1 else flat.reshape(-1, 1)
        out = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}
        out.update({f"q{int(round(q * 100)):02d}": np.quantile(flat, q, axis=0) for q in QUANTILES})
    out["count"] = np.array([n])
    return out


def _uint8_stats(pixels: np.ndarray) -> dict[str, np.ndarray]:
    """The statistics of [P, C] uint8 columns from their 256-bin histograms: the same numbers as on
    the sorted values (np.quantile's linear interpolation included), without sorting millions of pixels."""
    levels = np.arange(256, dtype=np.float64)
    hist = np.stack([np.bincount(pixels[:, c], minlength=256) for c in range(pixels.shape[1])]).astype(np.float64)
    total = hist.sum(1)
    mean = hist @ levels / total
    out = {"min": levels[(hist > 0).argmax(1)], "max": 255 - levels[(hist[:, ::-1] > 0).argmax(1)], "mean": mean,
           "std": np.sqrt(np.maximum(hist @ levels ** 2 / total - mean ** 2, 0.0))}
    cum = np.cumsum(hist, axis=1)
    for q in QUANTILES:
        pos = q * (total - 1)                              # index into the sorted values
        lo = np.array([np.searchsorted(c, np.floor(p), side="right") for c, p in zip(cum, pos)], dtype=np.float64)
        hi = np.array([np.searchsorted(c, np.floor(p) + 1, side="right") for c, p in zip(cum, pos)], dtype=np.float64)
        out[f"q{int(round(q * 100)):02d}"] = lo + (pos - np.floor(pos)) * (np.minimum(hi, 255) - lo)
    return out


def stats_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in stats.items()}


def aggregate_stats(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Dataset statistics from per-episode ones, the way LeRobot combines them: min of mins, max of
    maxes, count-weighted means and quantiles, and the pooled variance (within + between episodes)."""
    counts = np.array([float(s["count"][0]) for s in per_episode])
    shape = (-1,) + (1,) * np.asarray(per_episode[0]["mean"]).ndim
    w = (counts / counts.sum()).reshape(shape)
    means = np.stack([s["mean"] for s in per_episode])
    mean = (w * means).sum(0)
    var = (w * (np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2)).sum(0)
    out = {"min": np.min([s["min"] for s in per_episode], axis=0), "max": np.max([s["max"] for s in per_episode], axis=0),
           "mean": mean, "std": np.sqrt(var)}
    for q in per_episode[0]:
        if q.startswith("q"):
            out[q] = (w * np.stack([s[q] for s in per_episode])).sum(0)
    out["count"] = np.array([int(counts.sum())])
    return out
