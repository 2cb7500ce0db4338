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
                              /wrench/t_s.npy      sha256 + shape + dtype of every file, and
                              /frames/action.npy   `meta_sha256`, the digest of all of that
                              /frames/image.wrist.mp4   lossless H.264 (fawam.data.video)

An episode is written into a hidden temporary sibling (`.tmp-episode_000042-<host>-<pid>-<id>`),
meta.json last, then renamed onto its real name: a killed writer leaves at most a hidden temp
directory, which listing ignores and `clean_temp` removes.

Every reader goes through `read_meta`, which checks meta.json's digest (so an edited outcome,
variation or file list is refused like a flipped byte) and confines every file entry to the
episode directory; `verify_episode` adds the size and sha256 of every file, `load_episode` the
shape and dtype of every array. A damaged episode raises `EpisodeCorruptError` naming the
episode and the file; iteration and `scan` (training's episode selection) warn
(`CorruptEpisodeWarning`) and skip it, `verify` lists them (collection's check). Episodes written
before the digest (schema_version 1) are still read, their meta.json unchecked, with an
`UnsealedEpisodeWarning` per task directory.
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
from pathlib import Path, PurePosixPath
from typing import Callable, Iterable, Iterator

import numpy as np

from fawam.data.episode_dict import validate_episode
from fawam.data.video import VIDEO_FORMAT, is_video_stream, read_video, write_video
from fawam.files import TMP_PREFIX, atomic_dir, to_jsonable

SCHEMA_VERSION = 2                     # 2: meta.json carries META_DIGEST_KEY
DIGEST_SINCE_SCHEMA = 2
META_FILE = "meta.json"
META_DIGEST_KEY = "meta_sha256"
FILE_KEYS = ("group", "name", "format", "shape", "dtype", "bytes", "sha256")   # of every meta["files"] entry
EPISODE_RE = re.compile(r"^episode_(\d{6,})$")
TMP_RE = re.compile(r"^\.tmp-episode_(\d+)-(?P<host>[^-]*)-(?P<pid>\d+)-[0-9a-f]+$")
STALE_TMP_S = 24 * 3600.0              # a temp dir from another host is removed after this long


class EpisodeCorruptError(ValueError):
    """An episode directory whose files do not match its meta.json (truncated, corrupted, missing),
    or whose meta.json is unreadable, edited after writing or points outside the episode."""


class EpisodeExistsError(FileExistsError):
    """The episode's final directory already exists (written before, or by another writer)."""


class CorruptEpisodeWarning(UserWarning):
    """Issued when iteration over a store, or training's episode selection, skips a damaged episode."""


class UnsealedEpisodeWarning(UserWarning):
    """Issued when reading episodes written before meta.json carried a digest (schema_version 1)."""


# ---- the loaded episode -------------------------------------------------------------------------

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


def episode_index(path: str | os.PathLike) -> int:
    """The index in an episode directory's name (root/<task>/episode_000042 -> 42)."""
    return int(EPISODE_RE.match(Path(path).name).group(1))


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


# ---- digests -------------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def meta_digest(meta: dict) -> str:
    """sha256 of the sorted, compact JSON of every field of meta.json but the digest itself. The
    files' sizes and sha256 are fields, so this one value seals the whole episode: an edited
    outcome, variation or file list fails it like a flipped byte does. It catches damage and
    edits, not forgery (anyone can recompute it)."""
    rest = {k: v for k, v in meta.items() if k != META_DIGEST_KEY}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":"), allow_nan=False)
                          .encode()).hexdigest()


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
                write_video(tmp / rel, arr, rates[group])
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
    meta = json.loads(json.dumps(meta, allow_nan=False))   # the digest is of what a reader will parse
    meta[META_DIGEST_KEY] = meta_digest(meta)
    with open(tmp / META_FILE, "w") as f:
        json.dump(meta, f, indent=1, allow_nan=False)
        f.flush()
        if fsync:
            os.fsync(f.fileno())


# ---- reading -------------------------------------------------------------------------------------

def _refuse_nonfinite(constant: str):
    raise ValueError(f"non-finite number {constant}")


def read_meta(path: str | os.PathLike) -> dict:
    """meta.json of an episode, checked before anything trusts it: its digest, the layout of its
    file entries, and that each entry stays inside the episode directory. Raises
    EpisodeCorruptError naming the episode and what is wrong."""
    path = Path(path)
    try:
        with open(path / META_FILE) as f:
            meta = json.load(f, parse_constant=_refuse_nonfinite)   # written strict: NaN is an edit
    except FileNotFoundError as e:
        raise EpisodeCorruptError(f"episode {path}: no {META_FILE} (not a complete episode)") from e
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, a non-finite number
        raise EpisodeCorruptError(f"episode {path}: {META_FILE} is not valid JSON ({e})") from e
    if not (isinstance(meta, dict) and isinstance(meta.get("files"), dict) and isinstance(meta.get("streams"), dict)):
        raise EpisodeCorruptError(f"episode {path}: {META_FILE} lacks 'files'/'streams'")
    version = meta.get("schema_version", 0)
    if not isinstance(version, int):
        raise EpisodeCorruptError(f"episode {path}: {META_FILE} has schema_version {version!r}, not an integer")
    if version > SCHEMA_VERSION:
        raise EpisodeCorruptError(f"episode {path}: schema_version {version} is newer than "
                                  f"this reader ({SCHEMA_VERSION}); update fawam")
    if version >= DIGEST_SINCE_SCHEMA or META_DIGEST_KEY in meta:
        try:
            sealed = meta.get(META_DIGEST_KEY) == meta_digest(meta)
        except ValueError:  # a number beyond float range (1e999 parses as inf)
            sealed = False
        if not sealed:
            what = "does not match its digest" if META_DIGEST_KEY in meta else "has no digest"
            raise EpisodeCorruptError(f"episode {path}: {META_FILE} {what} (edited or damaged after writing); "
                                      "restore it or collect the episode again")
    else:  # one warning per task directory: the message names it, the default filter shows it once
        warnings.warn(f"{path.parent}: episodes written with schema_version {version} have no {META_FILE} digest; "
                      f"their {META_FILE} is read unchecked (collect them again to seal them)",
                      UnsealedEpisodeWarning, stacklevel=1)
    top = path.resolve()
    for rel, info in meta["files"].items():
        if not (isinstance(info, dict) and all(k in info for k in FILE_KEYS)
                and all(isinstance(info[k], str) for k in ("group", "name", "format", "dtype", "sha256"))
                and info["group"] in meta["streams"]):
            raise EpisodeCorruptError(f"episode {path}: {META_FILE} entry {rel!r} needs {FILE_KEYS} and a group "
                                      "of 'streams'")
        # No absolute path, no '..', no symlink leading out: meta.json never makes a reader open
        # a file elsewhere.
        if PurePosixPath(rel).is_absolute() or ".." in PurePosixPath(rel).parts \
                or not (path / rel).resolve().is_relative_to(top):
            raise EpisodeCorruptError(f"episode {path}: {META_FILE} entry {rel!r} points outside the episode directory")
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
                arr = read_video(path / rel)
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
        self.skipped: list[tuple[Path, str]] = []  # (episode, reason) of the last iteration or scan

    def tasks(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("."))

    def _episode_dirs(self, tasks: Iterable[str] | None) -> list[Path]:
        """Directories named episode_<index>, by task and index, complete or not."""
        out = []
        for t in (self.tasks() if tasks is None else tasks):
            d = self.root / t
            if d.is_dir():
                out += sorted((p for p in d.iterdir() if EPISODE_RE.match(p.name) and p.is_dir()), key=episode_index)
        return out

    def episodes(self, task: str | None = None) -> list[Path]:
        """Complete episode directories (named episode_<index>, holding meta.json), by task and index."""
        return [p for p in self._episode_dirs(None if task is None else [task]) if (p / META_FILE).is_file()]

    def completed_indices(self, task: str) -> set[int]:
        """Indices complete on disk (not verified: `verify` tells which of them are damaged)."""
        return {episode_index(p) for p in self.episodes(task)}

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

    def scan(self, tasks: Iterable[str] | None = None, keep: Callable[[dict], bool] | None = None
             ) -> list[tuple[Path, dict]]:
        """(path, meta) of every episode of `tasks` (default all) whose meta `keep` accepts, meta.json
        and files verified (no decoding). Damaged ones (as `verify` finds them) are left out, kept
        in `skipped` and named in one CorruptEpisodeWarning: training's episode selection, which
        one damaged episode must not stop."""
        self.skipped, out = [], []
        for p in self._episode_dirs(tasks):
            try:
                meta = read_meta(p)
                if keep is None or keep(meta):
                    out.append((p, verify_episode(p, meta)))
            except EpisodeCorruptError as e:
                self.skipped.append((p, str(e)))
        if self.skipped:
            warnings.warn(f"skipping {len(self.skipped)} damaged episode(s) under {self.root}: "
                          + "; ".join(reason for _, reason in self.skipped), CorruptEpisodeWarning, stacklevel=2)
        return out

    def verify(self, task: str | None = None) -> list[tuple[Path, str]]:
        """(episode, reason) for every damaged episode of `task` (default all): a directory under an
        episode's name whose meta.json is missing, unreadable or edited, or whose files fail their
        size / sha256 checks (no decoding). What collection asks after a run: a non-empty answer
        means those indices (`episode_index(path)`) are not complete; remove the directories (or
        write with overwrite=True) and collect them again."""
        bad = []
        for p in self._episode_dirs(None if task is None else [task]):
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
