"""Normalisation statistics, kept outside the networks and saved beside every checkpoint (SPEC 4).

Per named quantity and per dimension: mean, std, q01, q99 and the sample count. The networks see
(x - mean) / std (`mode = "mean_std"`, default: flow matching's noise is N(0, I), so unit-variance
targets); `mode = "quantile"` maps [q01, q99] to [-1, 1] instead (robust to outliers such as
impact spikes). Both sets are always stored, so the mode can change without recomputing.

A dimension whose std (or q99 - q01) is below `min_scale` is constant in the data (e.g. a
rotation the expert never uses); it is centred but not scaled, so float noise is not blown up.

Names used by the project: `action` (in the chosen representation), `proprio`, `wrench` (the
filtered wrench: the history window and the future chunk share it, so predicting "no change" is
the same number in both), `latent` (per latent channel, after stage 0).

Statistics must be finite (a NaN std is refused naming the quantity, never replaced by 1.0), and
`check_plausible` refuses inputs more than a multiple of the training scale from the training
centre, measured as the networks see them: |normalised value| <= `scales`. The default of 100
never touches real data: in-distribution values stay within a few scales, contact spikes and an
operator's pushes within a few tens; what it refuses are absurd values (1e30, float64's maximum,
a length in millimetres), which would overflow the networks into an all-NaN chunk.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

STATS_FILE = "normalizer.json"
MODES = ("mean_std", "quantile")
DEFAULT_INPUT_LIMIT_SCALES = 100.0


class OutOfRangeError(ValueError):
    """An input outside the plausible range of the data the statistics were computed on."""


@dataclass
class Stats:
    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray
    count: int

    @classmethod
    def of(cls, x: np.ndarray) -> "Stats":
        """Per-dimension statistics of x [..., D] over all leading axes."""
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(-1, x.shape[-1])
        if x.shape[0] == 0:
            raise ValueError("cannot compute statistics of an empty array")
        if not np.all(np.isfinite(x)):
            raise ValueError("statistics input contains NaN or inf")
        q01, q99 = np.quantile(x, [0.01, 0.99], axis=0)
        return cls(mean=x.mean(0), std=x.std(0), q01=q01, q99=q99, count=int(x.shape[0]))

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "q01": self.q01.tolist(),
                "q99": self.q99.tolist(), "count": self.count}

    @classmethod
    def from_dict(cls, d: dict) -> "Stats":
        return cls(**{k: np.asarray(d[k], dtype=np.float64) for k in ("mean", "std", "q01", "q99")},
                   count=int(d["count"]))

    def validate(self, name: str) -> None:
        """Finite [D] arrays, std >= 0, q01 <= q99, count >= 1; ValueError naming the quantity."""
        dim = np.shape(self.mean)
        for field in ("mean", "std", "q01", "q99"):
            a = getattr(self, field)
            if np.ndim(a) != 1 or np.shape(a) != dim:
                raise ValueError(f"statistics {name!r}: {field} has shape {np.shape(a)}, expected {dim} like mean")
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise ValueError(f"statistics {name!r}: {field}[{bad[0]}] is NaN or inf ({a[bad[0]]})")
        if np.any(self.std < 0):
            raise ValueError(f"statistics {name!r}: std[{np.flatnonzero(self.std < 0)[0]}] is negative")
        if np.any(self.q01 > self.q99):
            raise ValueError(f"statistics {name!r}: q01[{np.flatnonzero(self.q01 > self.q99)[0]}] > q99")
        if self.count < 1:
            raise ValueError(f"statistics {name!r}: count {self.count} < 1")


class Normalizer:
    def __init__(self, stats: dict[str, Stats] | None = None, mode: str = "mean_std", min_scale: float = 1e-6):
        if mode not in MODES:
            raise ValueError(f"normaliser mode {mode!r} not in {MODES}")
        self.min_scale = float(min_scale)
        if not (np.isfinite(self.min_scale) and self.min_scale >= 0):
            raise ValueError(f"normaliser min_scale must be finite and >= 0, got {min_scale}")
        self.stats: dict[str, Stats] = {}
        self.mode = mode
        for name, s in (stats or {}).items():
            self.add(name, s)

    def __contains__(self, name: str) -> bool:
        return name in self.stats

    def names(self) -> list[str]:
        return sorted(self.stats)

    def add(self, name: str, stats: Stats) -> None:
        stats.validate(name)
        self.stats[name] = stats

    def _get(self, name):
        if name not in self.stats:
            raise KeyError(f"no normalisation statistics for {name!r}; have {self.names()}")
        return self.stats[name]

    def center_scale(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(center, scale) so that normalised = (x - center) / scale."""
        s = self._get(name)
        if self.mode == "mean_std":
            center, scale = s.mean, s.std
        else:
            center, scale = (s.q99 + s.q01) / 2, (s.q99 - s.q01) / 2
        return center, np.where(scale > self.min_scale, scale, 1.0)

    def normalize(self, name: str, x):
        """x [..., D] (numpy or torch) -> normalised, same type; D must match the statistics."""
        center, scale = self.center_scale(name)
        return (x - _like(center, x)) / _like(scale, x)

    def unnormalize(self, name: str, x):
        center, scale = self.center_scale(name)
        return x * _like(scale, x) + _like(center, x)

    def check_plausible(self, name: str, x, scales: float = DEFAULT_INPUT_LIMIT_SCALES, label: str | None = None):
        """Refuse x [..., D] if any value lies more than `scales` training scales from the training
        centre (the normalised value's magnitude; see the module docstring). `label` names x in
        the error (default: the quantity's name)."""
        center, scale = self.center_scale(name)
        x = np.asarray(x, dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):      # float64's maximum overflows to inf: refused
            outside = ~(np.abs((x - center) / scale) <= scales)
        if outside.any():
            idx = np.unravel_index(np.flatnonzero(outside)[0], x.shape)
            d = idx[-1]
            lo, hi = center[d] - scales * scale[d], center[d] + scales * scale[d]
            raise OutOfRangeError(
                f"{label or name}[{', '.join(str(int(i)) for i in idx)}] = {x[idx]:.4g} is outside the plausible "
                f"range [{lo:.4g}, {hi:.4g}] of {name!r} ({scales:g} training scales around the training "
                f"centre; {int(outside.sum())} value(s) outside)")

    # ---- persistence --------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"format": "fawam-normalizer", "version": 1, "mode": self.mode, "min_scale": self.min_scale,
                "stats": {k: v.to_dict() for k, v in sorted(self.stats.items())}}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        if d.get("format") != "fawam-normalizer":
            raise ValueError("not a fawam normaliser file (missing format: fawam-normalizer)")
        return cls({k: Stats.from_dict(v) for k, v in d["stats"].items()}, d["mode"], d["min_scale"])

    def save(self, directory) -> Path:
        path = Path(directory) / STATS_FILE
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def load(cls, directory) -> "Normalizer":
        path = Path(directory) / STATS_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no normalisation statistics beside the checkpoint")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: {e}") from e


def _like(a: np.ndarray, x):
    """a as the same array type, dtype and device as x (numpy or torch) for broadcasting."""
    if isinstance(x, np.ndarray):
        return a.astype(x.dtype if x.dtype.kind == "f" else np.float64)
    import torch

    if isinstance(x, torch.Tensor):
        return torch.as_tensor(a, dtype=x.dtype, device=x.device)
    return a


def normalize_latents(normalizer: Normalizer, latents, channel_axis: int = -3):
    """Per-channel latent standardisation (the `latent` statistics) along the channel axis of
    [..., C, h, w], numpy or torch: what FAWAM's and the VLAs' policies and stages feed the networks."""
    return _move(normalizer.normalize("latent", _move(latents, channel_axis, -1)), -1, channel_axis)


def unnormalize_latents(normalizer: Normalizer, latents, channel_axis: int = -3):
    return _move(normalizer.unnormalize("latent", _move(latents, channel_axis, -1)), -1, channel_axis)


def _move(x, src, dst):
    return np.moveaxis(x, src, dst) if isinstance(x, np.ndarray) else x.movedim(src, dst)
