"""Stage 3: the force-guided residual corrector (paper Sec. 3.3, Appendix "Residual-Only"; SPEC 5).

    delta_a_{t+1:t+H_r}, g_t = Res_phi(e^w_{t-H_e+1:t}, c_t, a^base_{t+1:t+H_p}, w^pred_{t+1:t+H_p}, q_t)
    a^cor = a^base + [g_t > tau] delta_a

A dual-head MLP: two shared hidden layers of 256 with GELU and dropout 0.1, a residual head over
H_r steps and a gate head (a logit; sigmoid at inference). c_t comes from the world action
model's force encoder, frozen (it is held here, never trained, always in eval mode). A base
policy without one (a scripted chunk policy, a VLA baseline) gives the corrector its own encoder
of the same shape, trained with it from the intervention data (`train_encoder`): the wrench
window is the corrector's only view of contact, and a randomly initialised frozen encoder is a
fixed random projection of it. The residual-only ablation ("Res" of Table 2) reads c_t, the base
actions and proprio only.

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

from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn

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
    train_encoder: bool = False   # the encoder is the corrector's own, trained with it (no stage-2 encoder)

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
        self.force_encoder = force_encoder.requires_grad_(c.train_encoder)
        if not c.train_encoder:
            self.force_encoder.eval()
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
        if not self.config.train_encoder:
            self.force_encoder.eval()      # frozen: stays in eval whatever the trainer asks
        return self

    def trainable_parameters(self):
        return [p for n, p in self.named_parameters()
                if self.config.train_encoder or not n.startswith("force_encoder.")]

    def encode(self, wrench_window: torch.Tensor) -> torch.Tensor:
        """c_t [B, D_c] from the normalised filtered window [B, H_f, 6]; carries gradient only
        into the corrector's own encoder."""
        _check("wrench_window", wrench_window, (self.config.force.window, self.config.wrench_dim))
        with torch.set_grad_enabled(self.config.train_encoder and torch.is_grad_enabled()):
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
