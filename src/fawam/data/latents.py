"""On-disk cache of image latents per episode (stage 0's output, read by stages 1 and 2).

Layout: cache_root/<backbone_id>/<task>/episode_000042.npy  float16 [ceil(T / s), V, C, h, w]
                                        /episode_000042.json {fingerprint, cameras, shape, backbone_id, frame_stride}

Latents are kept for every s-th frame (`frame_stride`; row i = frame i * s).

`backbone_id` is the hash of the autoencoder checkpoint's weights, so latents of another
checkpoint live elsewhere and are never read; the episode fingerprint is the sha256 of the
episode's image files (from its meta.json) and its creation time, so a re-collected episode
makes its cached latents stale and they are recomputed. Files are written to a temporary name
and renamed, so a killed encoder leaves no half-written latents.

The data layer does not import the models: the caller passes `encode(images) -> latents`.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Callable

import numpy as np

from fawam.data.store import load_episode, read_meta


def episode_fingerprint(meta: dict, cameras) -> str:
    files = meta["files"]
    parts = [meta.get("created_utc", ""), str(meta.get("episode_index"))]
    for cam in cameras:
        rel = next((r for r, info in files.items() if info["group"] == "frames" and info["name"] == f"image.{cam}"), None)
        if rel is None:
            raise ValueError(f"episode {meta.get('task')}/{meta.get('episode_index')} has no image stream "
                             f"for camera {cam!r}; it has {sorted(i['name'] for i in files.values())}")
        parts.append(f"{cam}:{files[rel]['sha256']}")
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


class LatentCache:
    def __init__(self, root, backbone_id: str, cameras, frame_stride: int = 1):
        if not backbone_id:
            raise ValueError("a latent cache needs the backbone checkpoint's id")
        self.dir = Path(root) / backbone_id / f"stride{int(frame_stride)}"
        self.backbone_id = backbone_id
        self.cameras = tuple(cameras)
        self.frame_stride = int(frame_stride)

    def rows(self, num_frames: int) -> int:
        return -(-int(num_frames) // self.frame_stride)

    def _paths(self, episode_path: Path) -> tuple[Path, Path]:
        episode_path = Path(episode_path)
        base = self.dir / episode_path.parent.name / episode_path.name
        return base.with_suffix(".npy"), base.with_suffix(".json")

    def get(self, episode_path, meta: dict | None = None, mmap: bool = True) -> np.ndarray | None:
        """Cached latents of the episode, or None when absent or stale (other images, cameras, shape)."""
        arr_path, info_path = self._paths(episode_path)
        if not (arr_path.is_file() and info_path.is_file()):
            return None
        meta = meta or read_meta(episode_path)
        try:
            info = json.loads(info_path.read_text())
        except json.JSONDecodeError:
            return None
        if (info.get("fingerprint") != episode_fingerprint(meta, self.cameras)
                or tuple(info.get("cameras", ())) != self.cameras or info.get("backbone_id") != self.backbone_id):
            return None
        arr = np.load(arr_path, mmap_mode="r" if mmap else None, allow_pickle=False)
        if list(arr.shape) != info.get("shape") or arr.shape[0] != self.rows(meta["num_frames"]):
            return None
        return arr

    def put(self, episode_path, latents: np.ndarray, meta: dict | None = None) -> Path:
        arr_path, info_path = self._paths(episode_path)
        arr_path.parent.mkdir(parents=True, exist_ok=True)
        meta = meta or read_meta(episode_path)
        latents = np.ascontiguousarray(latents, dtype=np.float16)
        suffix = f".tmp-{os.getpid()}"
        tmp_arr = arr_path.with_name(arr_path.name + suffix)
        with open(tmp_arr, "wb") as f:
            np.save(f, latents, allow_pickle=False)
        info = {"fingerprint": episode_fingerprint(meta, self.cameras), "cameras": list(self.cameras),
                "shape": list(latents.shape), "backbone_id": self.backbone_id, "frame_stride": self.frame_stride,
                "episode": str(Path(episode_path).resolve())}
        tmp_info = info_path.with_name(info_path.name + suffix)
        tmp_info.write_text(json.dumps(info, indent=1))
        os.replace(tmp_arr, arr_path)      # array first: an info file always describes a complete array
        os.replace(tmp_info, info_path)
        return arr_path

    def ensure(self, episode_paths, encode: Callable[[dict], np.ndarray], progress=None) -> dict[Path, np.ndarray]:
        """Latents for every episode, encoding (and caching) those absent or stale.

        encode(images: {camera: [T', H, W, 3] uint8}) -> [T', V, C, h, w] in `self.cameras` order,
        called with every `frame_stride`-th frame.
        Returns {episode_path: memory-mapped float16 array}."""
        out, todo = {}, []
        for p in episode_paths:
            p = Path(p)
            meta = read_meta(p)
            arr = self.get(p, meta)
            if arr is None:
                todo.append((p, meta))
            else:
                out[p] = arr
        it = progress(todo) if (progress and todo) else todo
        for p, meta in it:
            ep = load_episode(p, images=True)
            images = ep.images()
            missing = [c for c in self.cameras if c not in images]
            if missing:
                raise ValueError(f"episode {p} has no images for cameras {missing}")
            lat = np.asarray(encode({c: images[c][::self.frame_stride] for c in self.cameras}))
            rows = self.rows(meta["num_frames"])
            if lat.shape[:2] != (rows, len(self.cameras)):
                raise ValueError(f"encode returned {lat.shape}, expected [{rows}, {len(self.cameras)}, C, h, w]")
            self.put(p, lat, meta)
            out[p] = self.get(p, meta)
        return out
