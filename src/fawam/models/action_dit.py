"""Stage 2: force-envisioned action decoder (Method, Force-Envisioned Action Model; SPEC 5).

Built on GE-Act: one action block per video block, block i cross-attends to video block i's
hidden state. Tokens: [proprio, z_1, ..., z_T], where z_t = [action_t (A), wrench_t (6)] is the
noisy joint trajectory Z = [A, W] of the paper. Each block is AdaLN-Zero conditioned on the flow
time; with `use_force_obs` its six AdaLN parameters get the paper's force offset
u_bar = u + MLP_f^(i)(c_t), c_t = Enc_f(wrench window), with the last layer of every MLP_f^(i)
zero-initialised so at init the decoder is exactly GE-Act's. One joint linear projection outputs
[actions, wrenches]; the loss is L_action + lambda_F * L_force.

Ablations (paper Table 2): use_force_obs=False drops Enc_f and the offsets (no "Obs");
predict_wrench=False drops the wrench half of Z and L_force (no "Pre"). Where c_t enters
(`force_entry`, beyond the paper): "adaln" (the paper's offsets), "token" (c_t projected to one
more token the chunk attends to, as TA-VLA's F/T token; no offsets) or "both".
"""

from dataclasses import dataclass, field

import torch
import torch.nn as nn

from .flow import action_wrench_loss, euler_sample, interpolate, sample_alpha, velocity_target
from .force import ForceEncoder, ForceEncoderConfig
from .layers import DiTBlock, FinalLayer, TimestepEmbedder, init_linears_

FORCE_ENTRIES = ("adaln", "token", "both")


@dataclass
class ActionDiTConfig:
    action_dim: int = 6           # A: target wrist pose [x, y, z, rx, ry, rz]; its representation
                                  # (delta from the current pose) is the data layer's (windows.py)
    wrench_dim: int = 6
    proprio_dim: int = 12         # P: wrist pose + wrist velocity (the env's proprio)
    chunk_len: int = 30           # T_a: 1 s of actions at 30 Hz, one chunk per 1 Hz query
    hidden_dim: int = 96
    depth: int = 6                # must equal the video DiT's depth
    num_heads: int = 2
    mlp_ratio: float = 4.0
    video_dim: int = 192          # width of the video hidden states
    use_force_obs: bool = True    # "Obs": Enc_f + force-conditioned AdaLN offsets
    force_entry: str = "adaln"    # where c_t enters with "Obs": adaln (paper) | token | both
    predict_wrench: bool = True   # "Pre": joint action-wrench prediction and L_force
    lambda_force: float = 1.0     # lambda_F (Appendix: 1)
    alpha_dist: str = "uniform"
    force: ForceEncoderConfig = field(default_factory=ForceEncoderConfig)

    def __post_init__(self):
        if self.force_entry not in FORCE_ENTRIES:
            raise ValueError(f"ActionDiTConfig.force_entry {self.force_entry!r} not in {FORCE_ENTRIES}")

    @property
    def z_dim(self):
        return self.action_dim + (self.wrench_dim if self.predict_wrench else 0)

    @property
    def force_offsets(self) -> bool:
        return self.use_force_obs and self.force_entry in ("adaln", "both")

    @property
    def force_token(self) -> bool:
        return self.use_force_obs and self.force_entry in ("token", "both")

    @property
    def prefix_len(self) -> int:
        """Tokens before the chunk's: proprio, and c_t's token where it has one."""
        return 1 + int(self.force_token)


class ActionDiT(nn.Module):
    def __init__(self, config: ActionDiTConfig):
        super().__init__()
        self.config = c = config
        D = c.hidden_dim
        self.z_embed = nn.Linear(c.z_dim, D)
        self.proprio_embed = nn.Linear(c.proprio_dim, D)
        self.pos_embed = nn.Parameter(torch.zeros(c.prefix_len + c.chunk_len, D))  # [proprio, (c_t), z]
        self.t_embedder = TimestepEmbedder(D)
        self.blocks = nn.ModuleList(
            DiTBlock(D, c.num_heads, c.mlp_ratio, context_dim=c.video_dim) for _ in range(c.depth))
        self.force_encoder, self.force_mlps, self.force_token = None, None, None
        if c.use_force_obs:
            self.force_encoder = ForceEncoder(c.force)
        if c.force_offsets:
            self.force_mlps = nn.ModuleList(                            # MLP_f^(i), one per block
                nn.Sequential(nn.Linear(c.force.out_dim, D), nn.GELU(), nn.Linear(D, 6 * D))
                for _ in range(c.depth))
        if c.force_token:
            self.force_token = nn.Linear(c.force.out_dim, D)           # c_t as one more token
        self.final_layer = FinalLayer(D, c.z_dim)                      # joint [actions, wrenches]
        self.initialize_weights()

    def initialize_weights(self):
        init_linears_(self)
        nn.init.normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        for block in self.blocks:
            # AdaLN-Zero, and a zero cross-attention output (PixArt-alpha): blocks start as identity.
            nn.init.constant_(block.adaLN_modulation[-1].weight, 0)
            nn.init.constant_(block.adaLN_modulation[-1].bias, 0)
            nn.init.constant_(block.cross_attn.proj.weight, 0)
            nn.init.constant_(block.cross_attn.proj.bias, 0)
        if self.force_mlps is not None:
            # Paper: the last layer of MLP_f is zero-initialised, so the force path changes nothing at init.
            for mlp in self.force_mlps:
                nn.init.constant_(mlp[-1].weight, 0)
                nn.init.constant_(mlp[-1].bias, 0)
        nn.init.constant_(self.final_layer.adaLN_modulation[-1].weight, 0)
        nn.init.constant_(self.final_layer.adaLN_modulation[-1].bias, 0)
        nn.init.constant_(self.final_layer.linear.weight, 0)
        nn.init.constant_(self.final_layer.linear.bias, 0)

    # ----------------------------------------------------------------------------- per-chunk state

    def encode_context(self, video_hidden):
        """Keys/values of every block's cross-attention over video block i's hidden state."""
        if len(video_hidden) != len(self.blocks):
            raise ValueError(f"{len(video_hidden)} video hidden states for {len(self.blocks)} action blocks: "
                             "the decoder needs one action block per video block")
        return [block.cross_attn.project_context(h) for block, h in zip(self.blocks, video_hidden)]

    def force_inputs(self, wrench_window):
        """(MLP_f^(i)(c_t) for every block, [B, 6D] each, or None; c_t's token [B, D] or None):
        both None without force input (or "Obs" off)."""
        if self.force_encoder is None or wrench_window is None:
            return None, None
        c_t = self.force_encoder(wrench_window)                         # [B, force_dim]
        offsets = [mlp(c_t) for mlp in self.force_mlps] if self.force_mlps is not None else None
        return offsets, (self.force_token(c_t) if self.force_token is not None else None)

    # ----------------------------------------------------------------------------- model

    def velocity(self, z_noisy, alpha, context_kv, proprio, force=(None, None)):
        """z_noisy [B, T, z_dim] at flow time alpha [B] -> velocity [B, T, z_dim]; `force` is
        `force_inputs`' (offsets, token)."""
        offsets, token = force
        prefix = [self.proprio_embed(proprio)[:, None]]
        if self.force_token is not None:       # its slot is there with or without a reading
            prefix.append(token[:, None] if token is not None else prefix[0].new_zeros(prefix[0].shape))
        x = torch.cat([*prefix, self.z_embed(z_noisy)], dim=1)         # [B, prefix + T, D]
        x = x + self.pos_embed
        c = self.t_embedder(alpha)                                      # [B, D]
        for i, block in enumerate(self.blocks):
            u = block.modulation(c)                                     # u_t^(i), [B, 6D]
            if offsets is not None:
                u = u + offsets[i]                                      # u_bar = u + MLP_f^(i)(c_t)
            x = block(x, u, context_kv[i])
        return self.final_layer(x[:, len(prefix):], c)                  # drop the proprio (and c_t) token

    def forward(self, z_noisy, alpha, video_hidden, proprio, wrench_window=None):
        """z_noisy [B, T, z_dim]; alpha [B]; video_hidden: list of [B, N, D_video], one per block;
        proprio [B, P]; wrench_window [B, 60, 6] or None -> velocity [B, T, z_dim]."""
        return self.velocity(z_noisy, alpha, self.encode_context(video_hidden), proprio,
                             self.force_inputs(wrench_window))

    # ----------------------------------------------------------------------------- training / use

    def loss(self, actions, video_hidden, proprio, wrench_window=None, future_wrench=None,
             mask=None, alpha=None, noise=None, generator=None):
        """L_stage2 = L_action + lambda_F * L_force (Method). actions [B, T, A], future_wrench
        [B, T, 6] (needed with predict_wrench), mask [B, T] (1 = valid step) or None.
        Returns a dict with "loss", "action" and, with predict_wrench, "force"."""
        c = self.config
        z = actions
        if c.predict_wrench:
            if future_wrench is None:
                raise ValueError("predict_wrench needs the future wrench chunk")
            z = torch.cat([actions, future_wrench], dim=-1)             # Z = [A, W], [B, T, A+6]
        B = z.shape[0]
        if alpha is None:
            alpha = sample_alpha(B, generator, c.alpha_dist, device=z.device)
        if noise is None:
            noise = torch.randn(z.shape, generator=generator, device=z.device, dtype=z.dtype)
        pred = self(interpolate(z, noise, alpha), alpha, video_hidden, proprio, wrench_window)
        return action_wrench_loss(pred, velocity_target(z, noise), c.action_dim, mask, c.predict_wrench,
                                  c.lambda_force)

    @torch.no_grad()
    def sample(self, video_hidden, proprio, wrench_window=None, steps=10, generator=None, noise=None):
        """Action chunk [B, T, A] and predicted wrench chunk [B, T, 6] (None without "Pre").
        The video context and force offsets are computed once and reused at every flow step.
        `noise` [B, T, z_dim] fixes the starting point (else drawn from `generator`)."""
        c = self.config
        context_kv = self.encode_context(video_hidden)
        force = self.force_inputs(wrench_window)
        velocity = lambda z, a: self.velocity(z, a, context_kv, proprio, force)  # noqa: E731
        shape = (proprio.shape[0], c.chunk_len, c.z_dim)
        z = euler_sample(velocity, shape, steps, generator, proprio.device, proprio.dtype, noise=noise)
        wrench = z[..., c.action_dim:] if c.predict_wrench else None
        return z[..., :c.action_dim], wrench
