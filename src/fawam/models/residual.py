"""Stage 3: the force-guided residual corrector (paper Sec. 3.3, Appendix "Residual-Only"; SPEC 5).

    delta_a_{t+1:t+H_r}, g_t = Res_phi(e^w_{t-H_e+1:t}, c_t, a^base_{t+1:t+H_p}, w^pred_{t+1:t+H_p}, q_t)
    a^cor = a^base + [g_t > tau] delta_a

A dual-head MLP: two shared hidden layers of 256 with GELU and dropout 0.1, a residual head over
H_r steps and a gate head (a logit; sigmoid at inference). c_t comes from the world action
model's force encoder, frozen (it is held here, never trained, always in eval mode). The
residual-only ablation ("Res" of Table 2) reads c_t, the base actions and proprio only.

Choices the paper leaves open (SPEC 5), made here and saved in every checkpoint's config:

- Rates: everything the corrector reads or writes is on the 30 Hz action grid, the grid the
  action model predicts its wrench chunk on (fawam.data.windows: the predicted wrench W_j is the
  filtered wrench at the end of action j's period). c_t still sees the 120 Hz filtered samples.
- H_e = 10 steps (0.33 s) of tracking error e_j = w^meas_j - w^pred_j, w^meas_j the filtered
  wrench at the end of executed step j (the predicted wrench's own definition). 0.33 s covers a
  contact event and the 0.2-0.3 s the intervention operator takes to react to it, so the onset
  of a deviation is in the window whenever the operator's correction starts. Error steps before
  the first executed step of an episode are zero.
- H_p = 10 steps (0.33 s) of upcoming base actions and predicted wrenches; past the chunk's end
  the runtime knows nothing newer, so both are padded with the chunk's last step (the same padding
  at training time: the dataset rebuilds each sample from the recorded chunks).
- H_r = 10 steps: at the paper's 10 Hz a call covers the 3 steps until the next call, with room
  for a late call; at 120 Hz the first step is used. The runtime applies residual[j] to the j-th
  upcoming step of the current chunk only.
- Representation: the residual is a delta target pose in the world frame (corrected - base,
  metres and XYZ hinge-angle radians, as the actions). Base actions enter as deltas from the
  current wrist pose (the action model's own `delta` representation), so the net sees how far
  the policy means to press relative to where the tool is, not where the board happens to be.
- Normalisation is outside the network (statistics saved beside the weights): `wrench` (the
  encoder's input; copied from the stage-2 checkpoint when its encoder is used, and also used
  for the predicted wrench, the same quantity), `wrench_error`, `base_delta`, `proprio`,
  `residual`. The gate threshold tau is a runtime setting, not part of the model.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from scipy.special import erf as _erf

from .force import ForceEncoder, ForceEncoderConfig
from .layers import init_linears_

VARIANTS = ("full", "res_only")


def norm_names(config: "ResidualConfig") -> tuple[str, ...]:
    """The normalisation statistics a corrector of this config reads."""
    return ("wrench", "base_delta", "proprio", "residual") + (("wrench_error",) if config.uses_prediction else ())


@dataclass
class ResidualConfig:
    variant: str = "full"         # "full" (the paper's FAWAM) or "res_only" (Table 2's Res row)
    error_steps: int = 10         # H_e: 30 Hz steps of wrench tracking error
    preview_steps: int = 10       # H_p: upcoming base actions and predicted wrenches
    residual_steps: int = 10      # H_r: residual steps predicted per call
    hidden_dim: int = 256
    dropout: float = 0.1
    proprio_dim: int = 12
    action_dim: int = 6
    wrench_dim: int = 6
    force: ForceEncoderConfig = field(default_factory=ForceEncoderConfig)

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"ResidualConfig.variant {self.variant!r} not in {VARIANTS}")
        for name in ("error_steps", "preview_steps", "residual_steps", "hidden_dim", "proprio_dim", "action_dim",
                     "wrench_dim"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ResidualConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ResidualConfig.dropout {self.dropout} must be in [0, 1)")
        if self.force.wrench_dim != self.wrench_dim:
            raise ValueError(f"force encoder wrench_dim {self.force.wrench_dim} != wrench_dim {self.wrench_dim}")

    @property
    def uses_prediction(self) -> bool:
        """The full corrector reads the predicted wrench (preview and tracking error)."""
        return self.variant == "full"

    @property
    def input_dim(self) -> int:
        d = self.force.out_dim + self.preview_steps * self.action_dim + self.proprio_dim
        if self.uses_prediction:
            d += self.error_steps * self.wrench_dim + self.preview_steps * self.wrench_dim
        return d

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ResidualConfig":
        d = dict(d)
        if "force" in d:
            d["force"] = ForceEncoderConfig(**d["force"])
        return cls(**d)


# ---- the network -----------------------------------------------------------------------------------

def feature_layout(config: ResidualConfig) -> tuple[str, ...]:
    """The order of the inputs in the MLP's input vector (Sec. 3.3's argument order)."""
    if config.uses_prediction:
        return ("wrench_error", "c_t", "base_delta", "pred_wrench", "proprio")
    return ("c_t", "base_delta", "proprio")


def _check(name: str, x: torch.Tensor, shape: tuple) -> None:
    """Shape ([B, *shape]) and finiteness of one input; errors name it."""
    if x.dim() != len(shape) + 1 or tuple(x.shape[1:]) != tuple(shape):
        raise ValueError(f"corrector input {name} has shape {tuple(x.shape)}, expected [B, {', '.join(map(str, shape))}]")
    if not torch.isfinite(x).all():
        raise ValueError(f"corrector input {name} contains NaN or inf")


class ResidualCorrector(nn.Module):
    """Res_phi: frozen force encoder + dual-head MLP. Inputs and outputs are normalised."""

    def __init__(self, config: ResidualConfig, force_encoder: ForceEncoder | None = None):
        super().__init__()
        config.validate()
        self.config = c = config
        if force_encoder is None:
            force_encoder = ForceEncoder(c.force)      # fresh (no stage-2 encoder yet): frozen at its init
        elif force_encoder.config != c.force:
            raise ValueError(f"force encoder config {force_encoder.config} differs from the corrector's {c.force}")
        self.force_encoder = force_encoder.requires_grad_(False).eval()
        self.trunk = nn.Sequential(
            nn.Linear(c.input_dim, c.hidden_dim), nn.GELU(), nn.Dropout(c.dropout),
            nn.Linear(c.hidden_dim, c.hidden_dim), nn.GELU(), nn.Dropout(c.dropout),
        )
        self.residual_head = nn.Linear(c.hidden_dim, c.residual_steps * c.action_dim)
        self.gate_head = nn.Linear(c.hidden_dim, 1)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        init_linears_(self.trunk)
        init_linears_(self.residual_head)
        init_linears_(self.gate_head)
        # Start from "change nothing": zero residual, gate logit 0 (the encoder keeps its weights).
        nn.init.zeros_(self.residual_head.weight)

    def train(self, mode: bool = True):
        super().train(mode)
        self.force_encoder.eval()          # frozen: stays in eval whatever the trainer asks
        return self

    def trainable_parameters(self):
        return [p for n, p in self.named_parameters() if not n.startswith("force_encoder.")]

    def encode(self, wrench_window: torch.Tensor) -> torch.Tensor:
        """c_t [B, D_c] from the normalised filtered window [B, H_f, 6]; never carries gradient."""
        _check("wrench_window", wrench_window, (self.config.force.window, self.config.wrench_dim))
        with torch.no_grad():
            return self.force_encoder(wrench_window)

    def forward(self, proprio, base_delta, wrench_window=None, pred_wrench=None, wrench_error=None, c_t=None):
        """proprio [B, 12], base_delta [B, H_p, 6], wrench_window [B, H_f, 6] (or c_t [B, D_c]),
        and for the full variant pred_wrench [B, H_p, 6] and wrench_error [B, H_e, 6], all
        normalised -> (residual [B, H_r, 6] normalised, gate logit [B])."""
        c = self.config
        if c_t is None:
            if wrench_window is None:
                raise ValueError("the corrector needs wrench_window (or a precomputed c_t)")
            c_t = self.encode(wrench_window)
        _check("c_t", c_t, (c.force.out_dim,))
        _check("proprio", proprio, (c.proprio_dim,))
        _check("base_delta", base_delta, (c.preview_steps, c.action_dim))
        named = {"c_t": c_t, "base_delta": base_delta.flatten(1), "proprio": proprio}
        if c.uses_prediction:
            if pred_wrench is None or wrench_error is None:
                raise ValueError("the full corrector needs pred_wrench and wrench_error "
                                 "(a policy without wrench prediction pairs with variant 'res_only')")
            _check("pred_wrench", pred_wrench, (c.preview_steps, c.wrench_dim))
            _check("wrench_error", wrench_error, (c.error_steps, c.wrench_dim))
            named.update(wrench_error=wrench_error.flatten(1), pred_wrench=pred_wrench.flatten(1))
        elif pred_wrench is not None or wrench_error is not None:
            raise ValueError("the residual-only corrector takes no pred_wrench / wrench_error "
                             "(paper Appendix: c_t, base actions and proprio only)")
        parts = [named[k] for k in feature_layout(c)]
        B = proprio.shape[0]
        if any(p.shape[0] != B for p in parts):
            raise ValueError(f"corrector inputs disagree on the batch size: {[tuple(p.shape) for p in parts]}")
        h = self.trunk(torch.cat(parts, dim=1))                     # [B, hidden]
        residual = self.residual_head(h).view(B, c.residual_steps, c.action_dim)
        return residual, self.gate_head(h).squeeze(1)


def corrector_loss(residual, gate_logit, residual_target, gate_label, mask=None, lambda_gate: float = 1.0) -> dict:
    """L_res = E[ ||delta_a - delta_a_gt||^2 + lambda_gate BCE(g, y) ] (Sec. 3.3). residual and
    target [B, H_r, 6] normalised, mask [B, H_r] (steps past the episode end are 0)."""
    se = (residual - residual_target).pow(2)                        # [B, H_r, 6]
    if mask is not None:
        se = se * mask[..., None]
        mse = se.sum() / (mask.sum().clamp(min=1.0) * residual.shape[-1])
    else:
        mse = se.mean()
    bce = nn.functional.binary_cross_entropy_with_logits(gate_logit, gate_label.float())
    return {"loss": mse + lambda_gate * bce, "mse": mse.detach(), "bce": bce.detach()}


# ---- what the corrector reads between calls (shared by the runtime and the training set) ----------

def upcoming(chunk: np.ndarray, index: int, steps: int) -> np.ndarray:
    """chunk[index : index + steps], padded with the chunk's last row past its end. [steps, D]"""
    T = len(chunk)
    rows = np.minimum(np.arange(index, index + steps), T - 1)
    return np.asarray(chunk, dtype=np.float64)[rows]


class CorrectorFeed:
    """The corrector's view of the chunk being executed: call `new_chunk` when a chunk starts
    applying, `inputs()` before a step, `step_done(measured)` after it, with `measured` the
    filtered wrench at the end of the step (the env's info["wrench_filtered"][-1])."""

    def __init__(self, config: ResidualConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        c = self.config
        self._errors = deque([np.zeros(c.wrench_dim)] * c.error_steps, maxlen=c.error_steps)
        self.actions = self.wrenches = None
        self.index = 0

    def new_chunk(self, actions, wrenches=None, index: int = 0) -> None:
        """A chunk [T, 6] (+ predicted wrenches [T, 6]) whose step `index` runs next (a late
        chunk spliced mid-way starts past 0)."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[1] != self.config.action_dim or not np.all(np.isfinite(actions)):
            raise ValueError(f"chunk actions must be a finite [T, {self.config.action_dim}] array, got {actions.shape}")
        if wrenches is not None:
            wrenches = np.asarray(wrenches, dtype=np.float64)
            if wrenches.shape != (len(actions), self.config.wrench_dim) or not np.all(np.isfinite(wrenches)):
                raise ValueError(f"chunk wrenches must be a finite [{len(actions)}, {self.config.wrench_dim}] array")
        elif self.config.uses_prediction:
            raise ValueError("the full corrector needs the chunk's predicted wrenches")
        self.actions, self.wrenches, self.index = actions, wrenches, int(index)

    def inputs(self) -> dict:
        """base_actions [H_p, 6] (absolute targets), and for the full variant pred_wrenches [H_p, 6]
        and wrench_error [H_e, 6] (oldest first)."""
        if self.actions is None:
            raise RuntimeError("CorrectorFeed: no chunk yet (call new_chunk)")
        c = self.config
        out = {"base_actions": upcoming(self.actions, self.index, c.preview_steps)}
        if c.uses_prediction:
            out["pred_wrenches"] = upcoming(self.wrenches, self.index, c.preview_steps)
            out["wrench_error"] = np.stack(self._errors)
        return out

    def step_done(self, measured_filtered) -> None:
        if self.actions is None:
            raise RuntimeError("CorrectorFeed: no chunk yet (call new_chunk)")
        if self.wrenches is not None:
            pred = self.wrenches[min(self.index, len(self.wrenches) - 1)]
            self._errors.append(np.asarray(measured_filtered, dtype=np.float64) - pred)
        self.index += 1


# ---- inference -----------------------------------------------------------------------------------

def _gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1.0 + _erf(x * np.float32(0.7071067811865476)))


class NumpyCorrector:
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

    def encode(self, wrench_window_n: np.ndarray) -> np.ndarray:
        """c_t [D_c] from the normalised window [H_f, 6]."""
        x = wrench_window_n.reshape(-1).astype(np.float32)
        (W1, b1), (W2, b2), (W3, b3) = self.encoder
        return _gelu(_gelu(x @ W1 + b1) @ W2 + b2) @ W3 + b3

    def __call__(self, features: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
        """Normalised inputs by name (wrench_window or c_t, ...) -> (residual [H_r, 6] normalised, logit)."""
        c = self.config
        named = dict(features)
        if "c_t" not in named:
            named["c_t"] = self.encode(named["wrench_window"])
        x = np.concatenate([np.asarray(named[k], np.float32).reshape(-1) for k in feature_layout(c)])
        (W1, b1), (W2, b2) = self.trunk
        h = _gelu(_gelu(x @ W1 + b1) @ W2 + b2)
        Wh, bh = self.head
        out = h @ Wh + bh
        return out[:-1].reshape(c.residual_steps, c.action_dim), float(out[-1])


class Corrector:
    """The corrector at runtime: normalisation outside the network, one call per corrector tick.

        corrector = Corrector.from_pretrained("runs/small/residual/final")
        residual, gate = corrector.step(obs["wrench"], obs["proprio"], **feed.inputs())
        corrected[j] = base[j] + (gate > tau) * residual[j]      # j = 0 .. H_r - 1, this chunk only

    `normalizer` is anything with `center_scale(name) -> (center, scale)` (fawam.data.normalize.Normalizer).
    """

    def __init__(self, model: ResidualCorrector, normalizer, backend: str = "numpy"):
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend {backend!r} must be 'numpy' (batch-1 CPU, the default) or 'torch'")
        self.model = model.eval()
        self.config = model.config
        self.backend = backend
        self._numpy = NumpyCorrector(self.model) if backend == "numpy" else None
        self._cs = {}
        for name in norm_names(self.config):
            center, scale = normalizer.center_scale(name)
            self._cs[name] = (np.asarray(center, np.float64), np.asarray(scale, np.float64))
        self.normalizer = normalizer

    @classmethod
    def from_pretrained(cls, directory, device: str = "cpu", backend: str = "numpy") -> "Corrector":
        # The checkpoint format and the statistics file belong to the floors above the models
        # (policies, data); imported here, at load time only, so the network stays importable alone.
        from fawam.data.normalize import Normalizer
        from fawam.policies.checkpoint import load_modules, read_config

        directory = Path(directory)
        config = read_config(directory)
        if config.get("stage") != "residual":
            raise ValueError(f"{directory} is a {config.get('stage')!r}-stage checkpoint, not a residual corrector")
        model = ResidualCorrector(ResidualConfig.from_dict(config["model"]))
        load_modules(directory, {"corrector": model})
        return cls(model.to(device), Normalizer.load(directory), backend=backend)

    def _norm(self, name: str, x: np.ndarray) -> np.ndarray:
        center, scale = self._cs[name]
        return (x - center) / scale

    def _array(self, name: str, x, shape: tuple) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"Corrector.step: {name} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Corrector.step: {name} contains NaN or inf")
        return a

    def step(self, wrench_window, proprio, base_actions, pred_wrenches=None, wrench_error=None) -> tuple[np.ndarray, float]:
        """One corrector call, batch 1, physical units in and out.

        wrench_window [H_f, 6] filtered, tared wrist wrench (obs["wrench"]); proprio [12];
        base_actions [H_p, 6] upcoming absolute target poses of the chunk; for the full variant
        pred_wrenches [H_p, 6] and wrench_error [H_e, 6] (CorrectorFeed.inputs gives all three).
        Returns (residual [H_r, 6] delta target poses, gate in [0, 1])."""
        c = self.config
        w = self._array("wrench_window", wrench_window, (c.force.window, c.wrench_dim))
        q = self._array("proprio", proprio, (c.proprio_dim,))
        a = self._array("base_actions", base_actions, (c.preview_steps, c.action_dim))
        x = {"wrench_window": self._norm("wrench", w), "proprio": self._norm("proprio", q),
             "base_delta": self._norm("base_delta", a - q[:6])}
        if c.uses_prediction:
            if pred_wrenches is None or wrench_error is None:
                raise ValueError("Corrector.step: the full corrector needs pred_wrenches and wrench_error")
            p = self._array("pred_wrenches", pred_wrenches, (c.preview_steps, c.wrench_dim))
            e = self._array("wrench_error", wrench_error, (c.error_steps, c.wrench_dim))
            x.update(pred_wrench=self._norm("wrench", p), wrench_error=self._norm("wrench_error", e))
        elif pred_wrenches is not None or wrench_error is not None:
            raise ValueError("Corrector.step: the residual-only corrector takes no pred_wrenches / wrench_error")
        if self._numpy is not None:
            residual, logit = self._numpy(x)
        else:
            t = {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32))[None] for k, v in x.items()}
            with torch.inference_mode():
                r, lg = self.model(t.pop("proprio"), t.pop("base_delta"), **t)
            residual, logit = r[0].double().numpy(), float(lg[0])
        center, scale = self._cs["residual"]
        return np.asarray(residual, np.float64) * scale + center, float(1.0 / (1.0 + np.exp(-logit)))
