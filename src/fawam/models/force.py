"""Force encoder Enc_f (Method, Eq. c_t = Enc_f(w_{t-H_f+1:t})).

A three-layer MLP of hidden width 256 with GELU over the flattened window of filtered wrenches
(0.5 s at 120 Hz = 60 x 6; Appendix, Hardware and Training Details). It is trained with the
action decoder and reused frozen by the residual corrector (SPEC 5), so it is its own module.
The wrench is normalised outside the model (SPEC 4).
"""

from dataclasses import dataclass

import torch.nn as nn

from .layers import init_linears_


@dataclass
class ForceEncoderConfig:
    window: int = 60        # H_f frames of filtered wrench (0.5 s at 120 Hz)
    wrench_dim: int = 6     # force xyz, torque xyz
    hidden_dim: int = 256
    out_dim: int = 256      # dim of the contact feature c_t


class ForceEncoder(nn.Module):
    def __init__(self, config: ForceEncoderConfig):
        super().__init__()
        self.config = config
        c = config
        self.net = nn.Sequential(
            nn.Flatten(1),                                  # [B, 60, 6] -> [B, 360]
            nn.Linear(c.window * c.wrench_dim, c.hidden_dim), nn.GELU(),
            nn.Linear(c.hidden_dim, c.hidden_dim), nn.GELU(),
            nn.Linear(c.hidden_dim, c.out_dim),
        )
        init_linears_(self)

    def forward(self, wrench_window):                       # [B, H_f, 6] -> c_t [B, out_dim]
        expected = (self.config.window, self.config.wrench_dim)
        if tuple(wrench_window.shape[1:]) != expected:
            raise ValueError(f"wrench window of shape {tuple(wrench_window.shape)}, expected [B, {expected[0]}, {expected[1]}]")
        return self.net(wrench_window)
