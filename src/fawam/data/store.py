"""The episode store: multi-rate episodes on disk, one directory per episode (SPEC section 4).

Each stream keeps its own rate and its own timestamps. Streams are grouped by rate; a group is
a set of equally long arrays, one of which is `t_s`:

    wrench  120 Hz   t_s [N], raw [N, 6], filtered [N, 6], contact_force_n [N] (privileged)
    frames   30 Hz   t_s [T], image.<camera> [T, H, W, 3] uint8, proprio [T, 12], action [T, 6], ...

`frames/action[k]` is the action applied after the observation of frame k (as in diffusion
policy's replay buffer and LeRobot's frames); wrench samples in (t_s[k], t_s[k + 1]] were
measured while it was applied. Any group may carry extra named streams (an intervention
episode adds `base_action`, `corrected_action`, `gate` to `frames`), and further groups at
other rates may be added.

Layout:

    root/<task>/episode_000042/meta.json          task, seed, variation, outcome, provenance,
                              /wrench/t_s.npy      and sha256 + shape + dtype of every file
                              /frames/action.npy
                              /frames/image.wrist.mp4   lossless H.264 (libx264rgb, crf 0)

An episode is written into a hidden temporary sibling (`.tmp-episode_000042-<host>-<pid>-<id>`),
meta.json last, then renamed onto its real name: a killed writer leaves at most a hidden temp
directory, which listing ignores and `clean_temp` removes. Reading checks the size and sha256
of every file and the shape and dtype of every array; a damaged episode raises
`EpisodeCorruptError` naming the episode and the file, and iteration over the store warns
(`CorruptEpisodeWarning`) and skips it.

Images are stored as lossless RGB H.264 (libx264rgb, crf 0, preset ultrafast): measured on a
recorded Erase Whiteboard episode (128x96, 3 cameras, 237 frames) it took 0.40 MB and ~50 ms to
encode, against 2.2 MB and ~300 ms for np.savez_compressed and 26 MB raw; lossy yuv420p crf 18
was 0.09 MB but moved thin ink edges by up to 170 grey levels (chroma subsampling), which is
not a trade worth making at 0.4 MB. Lossless also makes the round trip exact.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import subprocess
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np

from fawam.files import TMP_PREFIX, atomic_dir, to_jsonable

SCHEMA_VERSION = 1
META_FILE = "meta.json"
EPISODE_RE = re.compile(r"^episode_(\d{6,})$")
TMP_RE = re.compile(r"^\.tmp-episode_(\d+)-(?P<host>[^-]*)-(?P<pid>\d+)-[0-9a-f]+$")
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.]*$")
VIDEO_CODEC = "libx264rgb"
VIDEO_FORMAT = "mp4/libx264rgb-crf0"   # lossless RGB; any H.264 decoder with 4:4:4 support reads it
STALE_TMP_S = 24 * 3600.0              # a temp dir from another host is removed after this long


class EpisodeCorruptError(ValueError):
    """An episode directory whose files do not match its meta.json (truncated, corrupted, missing)."""


class EpisodeExistsError(FileExistsError):
    """The episode's final directory already exists (written before, or by another writer)."""


class CorruptEpisodeWarning(UserWarning):
    """Issued when iteration over a store skips a damaged episode."""


# ---- episode dict and dataclass ----------------------------------------------------------------

@dataclass
class Episode:
    """A loaded episode: `meta` (meta.json) and `streams[group][name] -> array`."""

    path: Path
    meta: dict
    streams: dict[str, dict[str, np.ndarray]] = field(repr=False)

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def index(self) -> int:
        return int(self.meta["episode_index"])

    @property
    def success(self) -> bool:
        return bool(self.meta.get("success", False))

    @property
    def wrench(self) -> dict[str, np.ndarray]:
        return self.streams["wrench"]

    @property
    def frames(self) -> dict[str, np.ndarray]:
        return self.streams["frames"]

    def images(self) -> dict[str, np.ndarray]:
        """camera -> [T, H, W, 3] uint8 (empty if loaded without images)."""
        return {k.split(".", 1)[1]: v for k, v in self.frames.items() if k.startswith("image.")}

    def rate_hz(self, group: str) -> float:
        return float(self.meta["streams"][group]["rate_hz"])


def episode_dir_name(index: int) -> str:
    return f"episode_{int(index):06d}"


def is_video_stream(arr: np.ndarray) -> bool:
    """uint8 [T, H, W, 3] arrays are stored as video, everything else as .npy."""
    return arr.dtype == np.uint8 and arr.ndim == 4 and arr.shape[-1] == 3


def validate_episode(episode: dict) -> None:
    """Raise ValueError for an episode dict the store cannot write faithfully."""
    meta, streams, rates = episode.get("meta"), episode.get("streams"), episode.get("rates_hz")
    if not isinstance(meta, dict) or not isinstance(streams, dict) or not isinstance(rates, dict):
        raise ValueError("an episode dict needs 'meta' (dict), 'streams' ({group: {name: array}}) and "
                         "'rates_hz' ({group: Hz})")
    for key in ("task", "episode_index"):
        if key not in meta:
            raise ValueError(f"episode meta needs {key!r}")
    if not NAME_RE.match(str(meta["task"])):
        raise ValueError(f"task name {meta['task']!r} must match {NAME_RE.pattern}")
    if int(meta["episode_index"]) < 0:
        raise ValueError(f"episode_index must be >= 0, got {meta['episode_index']}")
    if set(rates) != set(streams):
        raise ValueError(f"rates_hz groups {sorted(rates)} differ from stream groups {sorted(streams)}")
    for group, arrays in streams.items():
        if not NAME_RE.match(group):
            raise ValueError(f"group name {group!r} must match {NAME_RE.pattern}")
        if not (np.isfinite(rates[group]) and rates[group] > 0):
            raise ValueError(f"group {group!r}: rate {rates[group]} must be a positive number")
        if "t_s" not in arrays:
            raise ValueError(f"group {group!r} has no 't_s' stream; every rate keeps its own timestamps")
        t = np.asarray(arrays["t_s"])
        if t.ndim != 1:
            raise ValueError(f"group {group!r}: t_s must be 1-D, got shape {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise ValueError(f"group {group!r}: t_s must be strictly increasing")
        for name, arr in arrays.items():
            if not NAME_RE.match(name):
                raise ValueError(f"stream name {group}/{name!r} must match {NAME_RE.pattern}")
            arr = np.asarray(arr)
            if arr.dtype == object or arr.dtype.kind in "USV":
                raise ValueError(f"stream {group}/{name}: dtype {arr.dtype} is not a numeric array")
            if arr.ndim == 0 or len(arr) != len(t):
                raise ValueError(f"stream {group}/{name}: length {arr.shape[:1]} differs from t_s ({len(t)})")


# ---- provenance ----------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def _git_info() -> tuple[str | None, bool | None]:
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=5).stdout.strip() or None
        if commit is None:
            return None, None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10).stdout.strip() != ""
        return commit, dirty
    except (OSError, subprocess.SubprocessError):
        return None, None


def provenance() -> dict:
    """Package version, git commit (None outside a checkout) and creation time, for meta.json."""
    from fawam import __version__

    commit, dirty = _git_info()
    return {"fawam_version": __version__, "git_commit": commit, "git_dirty": dirty,
            "numpy_version": np.__version__}


# ---- file formats --------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_video(path: Path, frames: np.ndarray, fps: float) -> None:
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


def _read_video(path: Path) -> np.ndarray:
    import av

    with av.open(str(path)) as inp:
        frames = [f.to_ndarray(format="rgb24") for f in inp.decode(video=0)]
    if not frames:
        raise ValueError("no decodable frames")
    return np.stack(frames)


# ---- writing -------------------------------------------------------------------------------------

def _hostname() -> str:
    return re.sub(r"[^A-Za-z0-9_.]", "_", socket.gethostname())


def _writer_tag() -> str:
    """`<host>-<pid>-`: in a temporary episode's name, so clean_temp can tell whose it is."""
    return f"{_hostname()}-{os.getpid()}-"


def write_episode(root: str | os.PathLike, episode: dict, fsync: bool = True, overwrite: bool = False) -> Path:
    """Write `episode` = {"meta": {task, episode_index, ...}, "rates_hz": {group: Hz},
    "streams": {group: {name: array}}} to root/<task>/episode_<index>/ atomically; return the path.

    Raises EpisodeExistsError if that episode is already complete, unless `overwrite` (then the
    old one is swapped out after the new one is complete; for demos, not for collection)."""
    validate_episode(episode)
    task, index = str(episode["meta"]["task"]), int(episode["meta"]["episode_index"])
    task_dir = Path(root) / task
    final = task_dir / episode_dir_name(index)
    if final.exists() and not overwrite:
        raise EpisodeExistsError(f"episode {final} already exists; delete it to rewrite it")
    try:
        with atomic_dir(final, tag=_writer_tag(), replace=overwrite) as tmp:
            _write_files(tmp, episode, fsync)
    except FileExistsError as e:       # a complete one appeared meanwhile
        raise EpisodeExistsError(f"episode {final} appeared while writing (another writer?)") from e
    if fsync:
        _fsync(task_dir)
    return final


def _write_files(tmp: Path, episode: dict, fsync: bool) -> None:
    """Every stream file, then meta.json (its sha256 list describes complete files only)."""
    meta_in, rates = episode["meta"], episode["rates_hz"]
    files, streams_meta = {}, {}
    for group, arrays in episode["streams"].items():
        (tmp / group).mkdir()
        t = np.asarray(arrays["t_s"])
        streams_meta[group] = {"rate_hz": float(rates[group]), "length": int(len(t)), "names": list(arrays),
                               "t0_s": float(t[0]) if len(t) else None,
                               "t1_s": float(t[-1]) if len(t) else None}
        for name, arr in arrays.items():
            arr = np.asarray(arr)
            if is_video_stream(arr) and len(arr) > 0:
                rel, fmt = f"{group}/{name}.mp4", VIDEO_FORMAT
                _write_video(tmp / rel, arr, rates[group])
            else:
                rel, fmt = f"{group}/{name}.npy", "npy"
                np.save(tmp / rel, np.ascontiguousarray(arr), allow_pickle=False)
            if fsync:
                _fsync(tmp / rel)
            files[rel] = {"group": group, "name": name, "format": fmt, "shape": list(arr.shape),
                          "dtype": arr.dtype.str, "bytes": (tmp / rel).stat().st_size,
                          "sha256": _sha256(tmp / rel)}
    meta = {"schema_version": SCHEMA_VERSION, **to_jsonable(meta_in, nonfinite_as_null=True),
            "episode_index": int(meta_in["episode_index"]),
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "streams": streams_meta, "files": files}
    meta.setdefault("provenance", provenance())
    with open(tmp / META_FILE, "w") as f:
        json.dump(meta, f, indent=1, allow_nan=False)
        f.flush()
        if fsync:
            os.fsync(f.fileno())


# ---- reading -------------------------------------------------------------------------------------

def read_meta(path: str | os.PathLike) -> dict:
    path = Path(path)
    try:
        with open(path / META_FILE) as f:
            meta = json.load(f)
    except FileNotFoundError as e:
        raise EpisodeCorruptError(f"episode {path}: no {META_FILE} (not a complete episode)") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise EpisodeCorruptError(f"episode {path}: {META_FILE} is not valid JSON ({e})") from e
    if not isinstance(meta, dict) or "files" not in meta or "streams" not in meta:
        raise EpisodeCorruptError(f"episode {path}: {META_FILE} lacks 'files'/'streams'")
    if meta.get("schema_version", 0) > SCHEMA_VERSION:
        raise EpisodeCorruptError(f"episode {path}: schema_version {meta['schema_version']} is newer than "
                                  f"this reader ({SCHEMA_VERSION}); update fawam")
    return meta


def verify_episode(path: str | os.PathLike, meta: dict | None = None) -> dict:
    """Check size and sha256 of every data file against meta.json; return meta or raise."""
    path = Path(path)
    meta = meta or read_meta(path)
    for rel, info in meta["files"].items():
        p = path / rel
        if not p.is_file():
            raise EpisodeCorruptError(f"episode {path}: file {rel} is missing")
        size = p.stat().st_size
        if size != info["bytes"]:
            raise EpisodeCorruptError(f"episode {path}: file {rel} has {size} bytes, meta.json says "
                                      f"{info['bytes']} (truncated or overwritten)")
        if _sha256(p) != info["sha256"]:
            raise EpisodeCorruptError(f"episode {path}: file {rel} fails its sha256 check (corrupted)")
    return meta


def load_episode(path: str | os.PathLike, images: bool = True, verify: bool = True) -> Episode:
    """Load one episode; `images=False` skips decoding video streams (fast scans, statistics)."""
    path = Path(path)
    meta = read_meta(path)
    if verify:
        verify_episode(path, meta)
    streams: dict[str, dict[str, np.ndarray]] = {g: {} for g in meta["streams"]}
    for rel, info in meta["files"].items():
        if info["format"] != "npy" and not images:
            continue
        try:
            if info["format"] == "npy":
                arr = np.load(path / rel, allow_pickle=False)
            elif info["format"] == VIDEO_FORMAT:
                arr = _read_video(path / rel)
            else:
                raise EpisodeCorruptError(f"episode {path}: file {rel} has unknown format {info['format']!r}")
        except EpisodeCorruptError:
            raise
        except Exception as e:  # noqa: BLE001 - any decoder failure means a damaged file
            raise EpisodeCorruptError(f"episode {path}: file {rel} cannot be read ({type(e).__name__}: {e})") from e
        if list(arr.shape) != info["shape"] or arr.dtype.str != info["dtype"]:
            raise EpisodeCorruptError(f"episode {path}: file {rel} holds {arr.dtype.str} {list(arr.shape)}, "
                                      f"meta.json says {info['dtype']} {info['shape']}")
        streams[info["group"]][info["name"]] = arr
    return Episode(path=path, meta=meta, streams=streams)


# ---- the store -----------------------------------------------------------------------------------

def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a killed, unreaped writer is a zombie: dead for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


class EpisodeStore:
    """All episodes under `root` (root/<task>/episode_<index>/). Only complete episodes are listed;
    iteration verifies each one and skips damaged ones with a `CorruptEpisodeWarning`."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.skipped: list[tuple[Path, str]] = []  # (episode, reason) of the last iteration

    def tasks(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("."))

    def episodes(self, task: str | None = None) -> list[Path]:
        """Complete episode directories (named episode_<index>, holding meta.json), by task and index."""
        out = []
        for t in ([task] if task is not None else self.tasks()):
            d = self.root / t
            if not d.is_dir():
                continue
            eps = [(int(m.group(1)), p) for p in d.iterdir()
                   if (m := EPISODE_RE.match(p.name)) and (p / META_FILE).is_file()]
            out += [p for _, p in sorted(eps)]
        return out

    def completed_indices(self, task: str) -> set[int]:
        return {int(EPISODE_RE.match(p.name).group(1)) for p in self.episodes(task)}

    def path(self, task: str, index: int) -> Path:
        return self.root / task / episode_dir_name(index)

    def __len__(self) -> int:
        return len(self.episodes())

    def __iter__(self) -> Iterator[Episode]:
        return self.iter_episodes()

    def iter_episodes(self, task: str | None = None, images: bool = True) -> Iterator[Episode]:
        """Load and verify every complete episode; damaged ones are reported and skipped."""
        self.skipped = []
        for p in self.episodes(task):
            try:
                ep = load_episode(p, images=images)
            except EpisodeCorruptError as e:
                self.skipped.append((p, str(e)))
                warnings.warn(f"skipping damaged episode: {e}", CorruptEpisodeWarning, stacklevel=2)
                continue
            yield ep

    def verify(self, task: str | None = None) -> list[tuple[Path, str]]:
        """(episode, reason) for every complete episode whose files fail their checks (no decoding)."""
        bad = []
        for p in self.episodes(task):
            try:
                verify_episode(p)
            except EpisodeCorruptError as e:
                bad.append((p, str(e)))
        return bad

    def temp_dirs(self, task: str | None = None) -> list[Path]:
        out = []
        for t in ([task] if task is not None else self.tasks()):
            d = self.root / t
            if d.is_dir():
                out += sorted(p for p in d.iterdir() if p.is_dir() and p.name.startswith(TMP_PREFIX))
        return out

    def clean_temp(self, task: str | None = None, force: bool = False) -> list[Path]:
        """Remove temp directories left by killed writers; one whose writer still runs on this
        host is kept unless `force`. Returns the removed paths."""
        host = _hostname()
        removed = []
        for p in self.temp_dirs(task):
            m = TMP_RE.match(p.name)
            if not force and m is not None:
                if m.group("host") == host:
                    if _pid_alive(int(m.group("pid"))):
                        continue
                elif time.time() - p.stat().st_mtime < STALE_TMP_S:
                    continue
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
        return removed
