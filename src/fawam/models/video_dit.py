"""Stage 1: latent video world model (Method, Eq. L_stage1; SPEC 5).

A DiT over the latents of K memory frames and H future frames of V views (wrist, front, top).

Token layout: latents [B, V, F = K + H, C, h, w] are cut into p x p patches, giving P tokens per
frame and N = V * F * P tokens, kept in (view, frame, patch) order as x [B, N, D]. Within-view
blocks attend over the F * P tokens of one view (spatio-temporal attention); every
`cross_view_every`-th block attends over all N tokens jointly, as Genie Envisioner does.

Memory frames are clean: they are never noised, they are conditioned at alpha = 1 ("data" in the
paper's convention, i.e. GE's flow time 0), and they have no target: the model returns velocities
for the future frames only, so they are outside the loss by construction.
"""

from dataclasses import dataclass

import torch
import torch.nn as nn

from .flow import euler_sample, flow_loss, interpolate, sample_alpha, velocity_target
from .layers import DiTBlock, FinalLayer, TimestepEmbedder, init_linears_, sincos_2d


@dataclass
class VideoDiTConfig:
    num_views: int = 3            # wrist, front, top (SPEC 3)
    memory_frames: int = 2        # K
    future_frames: int = 2        # H
    latent_channels: int = 8
    latent_hw: tuple = (12, 16)   # 96 x 128 images at 8x downsampling
    patch_size: int = 2
    hidden_dim: int = 192
    depth: int = 6
    num_heads: int = 3
    mlp_ratio: float = 4.0
    cross_view_every: int = 3     # blocks 3, 6, 9, ... (1-based) attend across views; 0 = never
    num_tasks: int = 4
    vocab_size: int = 1024        # hashed bag-of-words instruction ids, 0 = padding
    alpha_dist: str = "uniform"   # flow-time distribution for training, see flow.sample_alpha


class VideoDiT(nn.Module):
    def __init__(self, config: VideoDiTConfig):
        super().__init__()
        self.config = c = config
        h, w = c.latent_hw
        if h % c.patch_size or w % c.patch_size:
            raise ValueError(f"latent_hw {c.latent_hw} not divisible by patch_size {c.patch_size}")
        self.grid = (h // c.patch_size, w // c.patch_size)
        self.num_patches = self.grid[0] * self.grid[1]                  # P tokens per frame
        self.num_frames = c.memory_frames + c.future_frames             # F
        patch_dim = c.latent_channels * c.patch_size ** 2
        D = c.hidden_dim

        self.patch_embed = nn.Linear(patch_dim, D)                      # = a stride-p conv
        self.register_buffer("pos_embed", sincos_2d(*self.grid, D), persistent=False)  # [P, D], fixed
        self.frame_embed = nn.Parameter(torch.zeros(self.num_frames, D))  # temporal, learned
        self.view_embed = nn.Parameter(torch.zeros(c.num_views, D))
        self.t_embedder = TimestepEmbedder(D)
        self.task_embed = nn.Embedding(c.num_tasks, D)
        self.instr_embed = nn.EmbeddingBag(c.vocab_size, D, mode="mean", padding_idx=0)
        self.blocks = nn.ModuleList(DiTBlock(D, c.num_heads, c.mlp_ratio) for _ in range(c.depth))
        self.final_layer = FinalLayer(D, patch_dim)
        self.initialize_weights()

    def initialize_weights(self):
        init_linears_(self)
        nn.init.normal_(self.frame_embed, std=0.02)
        nn.init.normal_(self.view_embed, std=0.02)
        nn.init.normal_(self.task_embed.weight, std=0.02)
        nn.init.normal_(self.instr_embed.weight, std=0.02)
        with torch.no_grad():
            self.instr_embed.weight[0].zero_()                          # padding id
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        # AdaLN-Zero: every block starts as the identity.
        for block in self.blocks:
            nn.init.constant_(block.adaLN_modulation[-1].weight, 0)
            nn.init.constant_(block.adaLN_modulation[-1].bias, 0)
        # Zero output: the initial velocity prediction is 0.
        nn.init.constant_(self.final_layer.adaLN_modulation[-1].weight, 0)
        nn.init.constant_(self.final_layer.adaLN_modulation[-1].bias, 0)
        nn.init.constant_(self.final_layer.linear.weight, 0)
        nn.init.constant_(self.final_layer.linear.bias, 0)

    def is_cross_view(self, i):
        n = self.config.cross_view_every
        return n > 0 and (i + 1) % n == 0

    # ----------------------------------------------------------------------------- patches

    def patchify(self, frames):                         # [B, V, F, C, h, w] -> [B, V, F, P, C*p*p]
        B, V, F, C, h, w = frames.shape
        p, (gh, gw) = self.config.patch_size, self.grid
        x = frames.reshape(B, V, F, C, gh, p, gw, p).permute(0, 1, 2, 4, 6, 3, 5, 7)
        return x.reshape(B, V, F, gh * gw, C * p * p)

    def unpatchify(self, x):                            # [B, V, F, P, C*p*p] -> [B, V, F, C, h, w]
        B, V, F = x.shape[:3]
        p, (gh, gw), C = self.config.patch_size, self.grid, self.config.latent_channels
        x = x.reshape(B, V, F, gh, gw, C, p, p).permute(0, 1, 2, 5, 3, 6, 4, 7)
        return x.reshape(B, V, F, C, gh * p, gw * p)

    # ----------------------------------------------------------------------------- model

    def frame_conditioning(self, alpha, task_id, instr_tokens=None):
        """Per-frame conditioning [B, F, D]: memory frames at alpha = 1 (clean data), future
        frames at the sampled alpha, plus the task and instruction embedding."""
        K, H = self.config.memory_frames, self.config.future_frames
        B = alpha.shape[0]
        c_task = self.task_embed(task_id)                               # [B, D]
        if instr_tokens is not None:
            c_task = c_task + self.instr_embed(instr_tokens)           # mean over non-pad ids
        frame_alpha = torch.cat([alpha.new_ones(B, K), alpha[:, None].expand(B, H)], dim=1)  # [B, F]
        return self.t_embedder(frame_alpha) + c_task[:, None]           # [B, F, D]

    def run_blocks(self, x_noisy, alpha, memory, task_id, instr_tokens=None):
        """-> tokens after the last block [B, V, F, P, D], conditioning [B, F, D], and the list of
        per-block hidden states, each [B, N = V*F*P, D] in (view, frame, patch) order."""
        c = self.config
        B, V, H = x_noisy.shape[:3]
        K, P, D = memory.shape[2], self.num_patches, c.hidden_dim
        if (V, K, H) != (c.num_views, c.memory_frames, c.future_frames):
            raise ValueError(f"(views, memory, future) frames {(V, K, H)}, the model expects "
                             f"{(c.num_views, c.memory_frames, c.future_frames)}")
        F = K + H

        frames = torch.cat([memory, x_noisy], dim=2)                    # [B, V, F, C, h, w]
        x = self.patch_embed(self.patchify(frames))                     # [B, V, F, P, D]
        x = x + self.pos_embed + self.frame_embed[:, None] + self.view_embed[:, None, None]

        cond = self.frame_conditioning(alpha, task_id, instr_tokens)    # [B, F, D]
        hidden = []
        for i, block in enumerate(self.blocks):
            u = block.modulation(cond)[:, None, :, None]                # [B, 1, F, 1, 6D], per frame
            if self.is_cross_view(i):
                x = block(x, u, attn_shape=(B, V * F * P, D))           # all views jointly
            else:
                x = block(x, u, attn_shape=(B * V, F * P, D))           # each view on its own
            hidden.append(x.view(B, V * F * P, D))
        return x, cond, hidden

    def forward(self, x_noisy, alpha, memory, task_id, instr_tokens=None, return_hidden=False):
        """x_noisy [B, V, H, C, h, w] future latents at flow time alpha [B]; memory
        [B, V, K, C, h, w] clean latents; task_id [B]; instr_tokens [B, L] int64 or None.
        -> velocity [B, V, H, C, h, w] (and the per-block hidden states [B, N, D] if asked)."""
        x, cond, hidden = self.run_blocks(x_noisy, alpha, memory, task_id, instr_tokens)
        K = self.config.memory_frames
        # Only future tokens are projected: memory frames have no target (SPEC 5). All future
        # frames share one alpha, so their conditioning is cond[:, K].
        x_future = x[:, :, K:]                                          # [B, V, H, P, D]
        B, V, H, P, D = x_future.shape
        out = self.final_layer(x_future.reshape(B, V * H * P, D), cond[:, K])  # [B, V*H*P, C*p*p]
        v = self.unpatchify(out.view(B, V, H, P, -1))                   # [B, V, H, C, h, w]
        return (v, hidden) if return_hidden else v

    # ----------------------------------------------------------------------------- training / use

    def loss(self, memory, future, task_id, instr_tokens=None, alpha=None, noise=None, generator=None):
        """Eq. L_stage1: || v(O_alpha, alpha, L, I_mem) - (O - eps) ||^2 over future frames only.
        alpha / noise may be given (tests fix them to overfit one batch)."""
        B = future.shape[0]
        if alpha is None:
            alpha = sample_alpha(B, generator, self.config.alpha_dist, device=future.device)
        if noise is None:
            noise = torch.randn(future.shape, generator=generator, device=future.device, dtype=future.dtype)
        pred = self(interpolate(future, noise, alpha), alpha, memory, task_id, instr_tokens)
        return flow_loss(pred, velocity_target(future, noise))

    def hidden_states(self, memory, task_id, instr_tokens=None, future_noisy=None, alpha=None, generator=None):
        """Per-block features for the action decoder (GE-Act), one video forward per chunk.

        By default the future frames are pure noise at alpha = 0, which needs no video
        denoising at inference; training of stage 2 must use the same choice as inference.
        """
        B, V, K, C, h, w = memory.shape
        if future_noisy is None:
            shape = (B, V, self.config.future_frames, C, h, w)
            future_noisy = torch.randn(shape, generator=generator, device=memory.device, dtype=memory.dtype)
        if alpha is None:
            alpha = memory.new_zeros(B)
        return self.run_blocks(future_noisy, alpha, memory, task_id, instr_tokens)[2]  # no final layer

    @torch.no_grad()
    def sample(self, memory, task_id, instr_tokens=None, steps=10, generator=None, noise=None):
        """Predict the future latents [B, V, H, C, h, w] by Euler integration from noise
        (`noise` [B, V, H, C, h, w] fixes the start; else drawn from `generator`)."""
        B, V, K, C, h, w = memory.shape
        shape = (B, V, self.config.future_frames, C, h, w)
        velocity = lambda x, a: self(x, a, memory, task_id, instr_tokens)  # noqa: E731
        return euler_sample(velocity, shape, steps, generator, memory.device, memory.dtype, noise=noise)
