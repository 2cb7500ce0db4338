"""The trained force-guided residual corrector as a policy (paper Sec. 3.3; SPEC 5): the checkpoint,
its normalisation, a NumPy copy of the network for batch-1 inference, and the one function that
builds the corrector's inputs for training and for the runtime.

    corrector = LearnedCorrector.from_pretrained("runs/small/residual/final")
    corrector.reset()
    residual, gate = corrector.step(inputs)    # fawam.runtime.corrector.Corrector, CorrectorInputs
    corrected[j] = base[chunk_step + j] + (gate > tau) * residual[j]     # j = 0 .. H_r - 1, this chunk only

Inputs (`corrector_features(config, inputs)`, physical units; fawam.models.residual fixes their order),
from the fields of a `fawam.runtime.corrector.CorrectorInputs` (read by name, no runtime import):

    wrench_window  [H_f, 6]  the 120 Hz filtered wrench, newest last (zeros before the episode)
    proprio        [12]      wrist pose + velocity now
    base_actions   [H_p, 6]  the chunk's actions from the step about to run, its last row repeated
                             past its end (the runtime holds the last action there)
    pred_wrench    [H_p, 6]  the chunk's predicted wrench of those steps, padded the same way
    wrench_error   [H_e, 6]  measured - predicted at the ends of the last H_e executed 30 Hz steps

The runtime calls the corrector on step boundaries, so the newest sample of its window, and every
4th one back, ends a step; a step's predicted wrench is W_j at its end (in simulation the loop
counts whole ticks), so the tracking error equals what training computes from the recorded
frames, bit for bit (the tracking error reads the predicted window at those samples only). The
corrector satisfies the runtime's protocol structurally (no runtime import).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from scipy.special import erf as _erf

from fawam.models.residual import ResidualConfig, ResidualCorrector, feature_layout, norm_names

TICKS_PER_STEP = 4  # 120 Hz wrench samples per 30 Hz action step


# ---- the inputs ----------------------------------------------------------------------------------

def pad_rows(rows: np.ndarray, start: int, count: int) -> np.ndarray:
    """rows[start : start + count], the last row repeated past the end. # [count, D]"""
    idx = np.minimum(np.arange(start, start + count), len(rows) - 1)
    return np.asarray(rows, dtype=np.float64)[idx]


def step_ends(window: np.ndarray, steps: int) -> np.ndarray:
    """The samples ending the last `steps` action steps of a 120 Hz window, oldest first. # [steps, D]"""
    return np.asarray(window, dtype=np.float64)[::-1][::TICKS_PER_STEP][:steps][::-1]


def corrector_features(config: ResidualConfig, inputs) -> dict[str, np.ndarray]:
    """The corrector's inputs by name, physical units (see the module docstring), from a
    CorrectorInputs (`inputs`: wrench_window, wrench_pred_window, chunk_actions, chunk_wrenches,
    chunk_step, proprio). The tracking error reads `wrench_pred_window` at the ends of the last
    H_e executed steps (where no prediction existed, the measurement itself: zero error); the
    prediction is unused, and may be None, for 'res_only'."""
    c = config
    out = {"wrench_window": np.asarray(inputs.wrench_window, dtype=np.float64),
           "proprio": np.asarray(inputs.proprio, dtype=np.float64),
           "base_actions": pad_rows(inputs.chunk_actions, inputs.chunk_step, c.preview_steps)}
    if c.uses_prediction:
        out["pred_wrench"] = pad_rows(inputs.chunk_wrenches, inputs.chunk_step, c.preview_steps)
        out["wrench_error"] = step_ends(out["wrench_window"], c.error_steps) - \
            step_ends(inputs.wrench_pred_window, c.error_steps)
    return out


# ---- the network in NumPy ------------------------------------------------------------------------

def _gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1.0 + _erf(x * np.float32(0.7071067811865476)))


class _NumpyNet:
    """A frozen float32 copy of a ResidualCorrector for batch-1 inference (eval mode: dropout off).

    At batch 1 the network is a few thousand multiply-adds per layer; torch's per-operation
    dispatch (~10 us a layer on this CPU) costs more than the arithmetic, numpy's matmul far less,
    which is what lets a corrector step fit 120 Hz with room to spare. The torch module stays the
    reference (tests compare the two); this copy is taken once and never trained."""

    def __init__(self, model: ResidualCorrector):
        def linears(seq):
            return [(m.weight.detach().cpu().numpy().T.astype(np.float32).copy(),
                     m.bias.detach().cpu().numpy().astype(np.float32).copy()) for m in seq if isinstance(m, nn.Linear)]
        self.config = model.config
        self.encoder = linears(model.force_encoder.net)
        self.trunk = linears(model.trunk)
        (Wr, br), (Wg, bg) = linears([model.residual_head])[0], linears([model.gate_head])[0]
        self.head = (np.concatenate([Wr, Wg], axis=1), np.concatenate([br, bg]))   # one matmul, both heads

    def __call__(self, x: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
        """Normalised inputs by name (wrench_window, ...) -> (residual [H_r, 6] normalised, gate logit)."""
        c = self.config
        (W1, b1), (W2, b2), (W3, b3) = self.encoder
        w = x["wrench_window"].reshape(-1).astype(np.float32)
        named = {**x, "c_t": _gelu(_gelu(w @ W1 + b1) @ W2 + b2) @ W3 + b3}
        v = np.concatenate([np.asarray(named[k], np.float32).reshape(-1) for k in feature_layout(c)])
        (W1, b1), (W2, b2) = self.trunk
        h = _gelu(_gelu(v @ W1 + b1) @ W2 + b2)
        Wh, bh = self.head
        out = h @ Wh + bh
        return out[:-1].reshape(c.residual_steps, c.action_dim), float(out[-1])


# ---- the policy ----------------------------------------------------------------------------------

class LearnedCorrector:
    """A trained corrector: normalisation outside the network, one call per corrector tick.

    `normalizer` is anything with `center_scale(name) -> (center, scale)` (fawam.data.normalize.Normalizer)."""

    def __init__(self, model: ResidualCorrector, normalizer, backend: str = "numpy"):
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend {backend!r} must be 'numpy' (batch-1 CPU, the default) or 'torch'")
        self.model = model.eval()
        self.config = c = model.config
        if c.error_steps * TICKS_PER_STEP > c.force.window:
            raise ValueError(f"H_e={c.error_steps} steps needs more than the {c.force.window}-sample wrench window")
        self._numpy = _NumpyNet(self.model) if backend == "numpy" else None
        self._cs = {}
        for name in norm_names(c):
            center, scale = normalizer.center_scale(name)
            self._cs[name] = (np.asarray(center, np.float64), np.asarray(scale, np.float64))
        self.normalizer = normalizer

    @classmethod
    def from_pretrained(cls, directory: str | Path, device: str = "cpu", backend: str = "numpy") -> "LearnedCorrector":
        from fawam.data.normalize import Normalizer
        from fawam.policies.checkpoint import load_modules, read_config

        directory = Path(directory)
        config = read_config(directory)
        if config.get("stage") != "residual":
            raise ValueError(f"{directory} is a {config.get('stage')!r}-stage checkpoint, not a residual corrector")
        model = ResidualCorrector(ResidualConfig.from_dict(config["model"]))
        load_modules(directory, {"corrector": model})
        return cls(model.to(device), Normalizer.load(directory), backend=backend)

    def reset(self) -> None:
        """A new episode: the corrector keeps no state between calls."""

    # ---- the runtime's Corrector protocol ------------------------------------------------------
    def features(self, inputs) -> dict[str, np.ndarray] | None:
        """The network's inputs from a CorrectorInputs; None when the full corrector lacks a wrench prediction."""
        c = self.config
        if c.uses_prediction and (inputs.wrench_pred_window is None or inputs.chunk_wrenches is None):
            return None
        return corrector_features(c, inputs)

    def step(self, inputs) -> tuple[np.ndarray, float]:
        x = self.features(inputs)
        if x is None:   # a chunk without a predicted wrench cannot be corrected by the full corrector
            return np.zeros((self.config.residual_steps, self.config.action_dim)), 0.0
        return self.predict(x)

    # ---- the network on one sample -------------------------------------------------------------
    def _array(self, name: str, x, shape: tuple) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"LearnedCorrector: {name} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"LearnedCorrector: {name} contains NaN or inf")
        return a

    def _norm(self, name: str, x: np.ndarray) -> np.ndarray:
        center, scale = self._cs[name]
        return (x - center) / scale

    def predict(self, features: dict) -> tuple[np.ndarray, float]:
        """Inputs by name (physical units, `corrector_features`) -> (residual [H_r, 6] delta target
        poses, gate in [0, 1])."""
        c = self.config
        w = self._array("wrench_window", features.get("wrench_window"), (c.force.window, c.wrench_dim))
        q = self._array("proprio", features.get("proprio"), (c.proprio_dim,))
        a = self._array("base_actions", features.get("base_actions"), (c.preview_steps, c.action_dim))
        x = {"wrench_window": self._norm("wrench", w), "proprio": self._norm("proprio", q),
             "base_delta": self._norm("base_delta", a - q[:6])}
        given = [k for k in ("pred_wrench", "wrench_error") if features.get(k) is not None]
        if c.uses_prediction:
            if len(given) < 2:
                raise ValueError("LearnedCorrector: the full corrector needs pred_wrench and wrench_error")
            p = self._array("pred_wrench", features["pred_wrench"], (c.preview_steps, c.wrench_dim))
            e = self._array("wrench_error", features["wrench_error"], (c.error_steps, c.wrench_dim))
            x.update(pred_wrench=self._norm("wrench", p), wrench_error=self._norm("wrench_error", e))
        elif given:
            raise ValueError("LearnedCorrector: the residual-only corrector takes no pred_wrench / wrench_error")
        if self._numpy is not None:
            residual, logit = self._numpy(x)
        else:
            t = {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))[None] for k, v in x.items()}
            with torch.inference_mode():
                r, lg = self.model(t.pop("proprio"), t.pop("base_delta"), **t)
            residual, logit = r[0].double().numpy(), float(lg[0])
        center, scale = self._cs["residual"]
        return np.asarray(residual, np.float64) * scale + center, float(1.0 / (1.0 + np.exp(-logit)))
