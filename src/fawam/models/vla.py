"""Baselines: a pi-style vision-language-action model and its force-aware variants (issue 10).

pi0 / pi0.5 at our scale, with no world model: a vision-language prefix and a flow-matching
action expert over the chunk (Black et al., 2024).

Prefix: tokens [image patches of the current frame's latents of every view (stage 0's
autoencoder, the same latents FAWAM's video model reads), the instruction's word ids (hashed
words, fawam.data.instruction; padding is an ordinary token, as it is the same for every sample
of a task), one task token]; DiT blocks AdaLN-modulated by the task embedding.
Action expert: tokens [proprio, (TA-VLA: one force-history token), z_1 .. z_T] with z_t the
noisy action (and, for TA-VLA, wrench) of step t; DiT blocks on the flow time, every block
cross-attending to the prefix output (pi0's expert attends to the VLM's tokens).

`force` picks the variant:
    none      pi0.5-style: vision and language only, the wrench is never read
    forcevla  ForceVLA's FVLMoE (Yu et al., 2025): the current F/T reading as a token, fused with
              the prefix tokens by a self-attention + mixture-of-experts block (4 experts, top-1
              routing, Switch Transformer load-balancing loss added with weight lambda_balance);
              the fused tokens are the expert's context
    tavla     TA-VLA (Zhang et al., 2025): the F/T history (the 60-sample window) through an MLP
              into one action-expert token, and the future wrench chunk predicted jointly by the
              same flow (z_t = [a_t, w_t]) with weight lambda_force = 0.1
The force inputs' last projections are zero-initialised: at init the output ignores the wrench,
and training starts from the vision-only model's behaviour.
"""

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .flow import action_wrench_loss, euler_sample, interpolate, sample_alpha, velocity_target
from .layers import DiTBlock, FinalLayer, Mlp, SelfAttention, TimestepEmbedder, init_linears_, sincos_2d

FORCE_VARIANTS = ("none", "forcevla", "tavla")


@dataclass
class VlaConfig:
    force: str = "none"           # FORCE_VARIANTS
    num_views: int = 3
    latent_channels: int = 8
    latent_hw: tuple = (12, 16)
    patch_size: int = 4           # 12 tokens per view at 12 x 16 latents
    num_tasks: int = 4
    vocab_size: int = 1024
    instruction_len: int = 16
    prefix_dim: int = 192
    prefix_depth: int = 6
    prefix_heads: int = 3
    action_dim: int = 6
    wrench_dim: int = 6
    proprio_dim: int = 12
    chunk_len: int = 30
    hidden_dim: int = 96          # action expert width
    depth: int = 6
    num_heads: int = 2
    mlp_ratio: float = 4.0
    wrench_window: int = 60       # TA-VLA's F/T history (0.5 s at 120 Hz)
    force_hidden_dim: int = 256   # TA-VLA's history MLP
    num_experts: int = 4          # ForceVLA's FVLMoE
    lambda_balance: float = 0.01  # Switch Transformer's weight of the load-balancing loss
    lambda_force: float = 0.1     # TA-VLA's weight of the wrench target
    alpha_dist: str = "uniform"

    def __post_init__(self):
        if self.force not in FORCE_VARIANTS:
            raise ValueError(f"VlaConfig.force {self.force!r} not in {FORCE_VARIANTS}")
        h, w = self.latent_hw
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(f"latent_hw {tuple(self.latent_hw)} not divisible by patch_size {self.patch_size}")
        for name, dim, heads in (("prefix", self.prefix_dim, self.prefix_heads),
                                 ("expert", self.hidden_dim, self.num_heads)):
            if dim % heads:
                raise ValueError(f"{name} width {dim} is not divisible by its {heads} heads")

    @property
    def predict_wrench(self) -> bool:
        return self.force == "tavla"

    @property
    def z_dim(self) -> int:
        return self.action_dim + (self.wrench_dim if self.predict_wrench else 0)


#################################################################################
#                 ForceVLA's FVLMoE: top-1 mixture of experts                   #
#################################################################################

def load_balancing_loss(probs, expert_idx, num_experts):
    """Switch Transformer's auxiliary loss E * sum_e f_e * P_e (f_e: fraction of tokens routed to
    expert e, P_e: mean router probability of e). With confident routing it is E * sum_e f_e^2:
    1 when every expert gets the same share, E when one expert gets every token. It is a product of
    batch means, so under DDP each process's value (over its tokens, as Switch does per device)
    differs slightly from the one-process value; the action loss does not."""
    probs = probs.reshape(-1, num_experts)
    share = F.one_hot(expert_idx.reshape(-1), num_experts).to(probs.dtype).mean(0)   # f_e, no gradient
    return num_experts * (share * probs.mean(0)).sum()


class TopOneMoE(nn.Module):
    """Each token goes to its router's top expert; the output is scaled by that expert's
    probability so the router gets a gradient (Switch Transformer). Every expert runs, on its
    tokens or on none, so each gets a (zero) gradient every step, as DDP requires."""

    def __init__(self, dim, hidden_dim, num_experts):
        super().__init__()
        self.num_experts = num_experts
        self.router = nn.Linear(dim, num_experts)
        self.experts = nn.ModuleList(Mlp(dim, hidden_dim) for _ in range(num_experts))

    def forward(self, x):                                               # [B, N, D] -> [B, N, D], loss
        probs = self.router(x).softmax(-1)                              # [B, N, E]
        top_p, top_i = probs.max(-1)                                    # [B, N]
        out = torch.zeros_like(x)
        for e, expert in enumerate(self.experts):
            sel = top_i == e
            out[sel] = expert(x[sel]) * top_p[sel].unsqueeze(-1)
        return out, load_balancing_loss(probs, top_i, self.num_experts)


class ForceFusion(nn.Module):
    """FVLMoE: [prefix tokens; force token] -> self-attention, then the top-1 MoE (pre-norm residual)."""

    def __init__(self, dim, num_heads, mlp_ratio, num_experts):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SelfAttention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim)
        self.moe = TopOneMoE(dim, int(dim * mlp_ratio), num_experts)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        h, balance = self.moe(self.norm2(x))
        return x + h, balance


#################################################################################
#                                  The VLA                                      #
#################################################################################

class Vla(nn.Module):
    def __init__(self, config: VlaConfig):
        super().__init__()
        self.config = c = config
        Dp, D = c.prefix_dim, c.hidden_dim
        self.grid = (c.latent_hw[0] // c.patch_size, c.latent_hw[1] // c.patch_size)
        # prefix
        self.patch_embed = nn.Linear(c.latent_channels * c.patch_size ** 2, Dp)
        self.register_buffer("patch_pos", sincos_2d(*self.grid, Dp), persistent=False)   # [P, Dp], fixed
        self.view_embed = nn.Parameter(torch.zeros(c.num_views, Dp))
        self.word_embed = nn.Embedding(c.vocab_size, Dp)
        self.word_pos = nn.Parameter(torch.zeros(c.instruction_len, Dp))
        self.task_embed = nn.Embedding(c.num_tasks, Dp)
        self.prefix_blocks = nn.ModuleList(DiTBlock(Dp, c.prefix_heads, c.mlp_ratio) for _ in range(c.prefix_depth))
        self.prefix_norm = nn.LayerNorm(Dp)
        self.force_token, self.fusion, self.history_mlp = None, None, None
        if c.force == "forcevla":
            self.force_token = nn.Linear(c.wrench_dim, Dp)              # the current F/T reading
            self.force_type = nn.Parameter(torch.zeros(Dp))
            self.fusion = ForceFusion(Dp, c.prefix_heads, c.mlp_ratio, c.num_experts)
        # action expert
        self.z_embed = nn.Linear(c.z_dim, D)
        self.proprio_embed = nn.Linear(c.proprio_dim, D)
        if c.force == "tavla":
            self.history_mlp = nn.Sequential(
                nn.Flatten(1), nn.Linear(c.wrench_window * c.wrench_dim, c.force_hidden_dim), nn.GELU(),
                nn.Linear(c.force_hidden_dim, D))                        # one expert token
        self.num_cond_tokens = 1 + (c.force == "tavla")                 # proprio (+ force history)
        self.pos_embed = nn.Parameter(torch.zeros(self.num_cond_tokens + c.chunk_len, D))
        self.t_embedder = TimestepEmbedder(D)
        self.blocks = nn.ModuleList(DiTBlock(D, c.num_heads, c.mlp_ratio, context_dim=Dp) for _ in range(c.depth))
        self.final_layer = FinalLayer(D, c.z_dim)
        self.initialize_weights()

    def initialize_weights(self):
        init_linears_(self)
        for p in (self.view_embed, self.word_pos, self.pos_embed, self.word_embed.weight, self.task_embed.weight):
            nn.init.normal_(p, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embedder.mlp[2].weight, std=0.02)
        for block in [*self.prefix_blocks, *self.blocks]:               # AdaLN-Zero: identity blocks
            nn.init.constant_(block.adaLN_modulation[-1].weight, 0)
            nn.init.constant_(block.adaLN_modulation[-1].bias, 0)
        for block in self.blocks:                                       # zero cross-attention output
            nn.init.constant_(block.cross_attn.proj.weight, 0)
            nn.init.constant_(block.cross_attn.proj.bias, 0)
        # The force inputs start at zero: at init the model ignores the wrench.
        if self.force_token is not None:
            nn.init.constant_(self.force_token.weight, 0)
            nn.init.normal_(self.force_type, std=0.02)
        if self.history_mlp is not None:
            nn.init.constant_(self.history_mlp[-1].weight, 0)
            nn.init.constant_(self.history_mlp[-1].bias, 0)
        for p in (self.final_layer.adaLN_modulation[-1].weight, self.final_layer.adaLN_modulation[-1].bias,
                  self.final_layer.linear.weight, self.final_layer.linear.bias):
            nn.init.constant_(p, 0)

    # ----------------------------------------------------------------------------- prefix

    def patchify(self, latents):                        # [B, V, C, h, w] -> [B, V, P, C*p*p]
        B, V, C, h, w = latents.shape
        p, (gh, gw) = self.config.patch_size, self.grid
        x = latents.reshape(B, V, C, gh, p, gw, p).permute(0, 1, 3, 5, 2, 4, 6)
        return x.reshape(B, V, gh * gw, C * p * p)

    def prefix(self, latents, task_id, instr_tokens, wrench_now=None):
        """latents [B, V, C, h, w] (normalised, current frame); task_id [B]; instr_tokens [B, L];
        wrench_now [B, 6] (forcevla) -> the expert's context [B, M, Dp] and the load-balancing
        loss (None without the MoE)."""
        c = self.config
        B, V = latents.shape[:2]
        if V != c.num_views:
            raise ValueError(f"{V} views, the model expects {c.num_views}")
        img = self.patch_embed(self.patchify(latents)) + self.patch_pos + self.view_embed[:, None]  # [B, V, P, Dp]
        task = self.task_embed(task_id)                                 # [B, Dp]
        x = torch.cat([img.reshape(B, -1, c.prefix_dim), self.word_embed(instr_tokens) + self.word_pos,
                       task[:, None]], dim=1)                           # [B, V*P + L + 1, Dp]
        for block in self.prefix_blocks:
            x = block(x, block.modulation(task))
        x = self.prefix_norm(x)
        if self.fusion is None:
            return x, None
        if wrench_now is None:
            raise ValueError("the forcevla variant needs the current wrench")
        force = (self.force_token(wrench_now) + self.force_type)[:, None]   # [B, 1, Dp]
        return self.fusion(torch.cat([x, force], dim=1))

    def condition_tokens(self, proprio, wrench_window=None):
        """[B, 1 (+1), D]: proprio, and for tavla the F/T history token."""
        tokens = [self.proprio_embed(proprio)[:, None]]
        if self.history_mlp is not None:
            if wrench_window is None:
                raise ValueError("the tavla variant needs the wrench window")
            expected = (self.config.wrench_window, self.config.wrench_dim)
            if tuple(wrench_window.shape[1:]) != expected:
                raise ValueError(f"wrench window of shape {tuple(wrench_window.shape)}, expected [B, {expected}]")
            tokens.append(self.history_mlp(wrench_window)[:, None])
        return torch.cat(tokens, dim=1)

    # ----------------------------------------------------------------------------- action expert

    def velocity(self, z_noisy, alpha, context_kv, cond_tokens):
        """z_noisy [B, T, z_dim] at flow time alpha [B] -> velocity [B, T, z_dim]."""
        x = torch.cat([cond_tokens, self.z_embed(z_noisy)], dim=1) + self.pos_embed
        t = self.t_embedder(alpha)                                      # [B, D]
        for block, kv in zip(self.blocks, context_kv):
            x = block(x, block.modulation(t), kv)
        return self.final_layer(x[:, self.num_cond_tokens:], t)

    def encode(self, latents, task_id, instr_tokens, proprio, wrench_window=None):
        """Per-chunk state, computed once and reused at every flow step: every block's keys/values
        over the context, the condition tokens, and the load-balancing loss."""
        wrench_now = None if wrench_window is None else wrench_window[:, -1]
        context, balance = self.prefix(latents, task_id, instr_tokens, wrench_now)
        kv = [block.cross_attn.project_context(context) for block in self.blocks]
        return kv, self.condition_tokens(proprio, wrench_window), balance

    # ----------------------------------------------------------------------------- training / use

    def loss(self, actions, latents, task_id, instr_tokens, proprio, wrench_window=None, future_wrench=None,
             mask=None, alpha=None, noise=None, generator=None):
        """L = L_action (+ lambda_force L_force, tavla) (+ lambda_balance L_balance, forcevla).
        actions / future_wrench [B, T, 6] normalised; mask [B, T] (1 = valid step) or None."""
        c = self.config
        z = actions
        if c.predict_wrench:
            if future_wrench is None:
                raise ValueError("the tavla variant needs the future wrench chunk")
            z = torch.cat([actions, future_wrench], dim=-1)             # [B, T, 12]
        if alpha is None:
            alpha = sample_alpha(z.shape[0], generator, c.alpha_dist, device=z.device)
        if noise is None:
            noise = torch.randn(z.shape, generator=generator, device=z.device, dtype=z.dtype)
        kv, cond, balance = self.encode(latents, task_id, instr_tokens, proprio, wrench_window)
        pred = self.velocity(interpolate(z, noise, alpha), alpha, kv, cond)
        out = action_wrench_loss(pred, velocity_target(z, noise), c.action_dim, mask, c.predict_wrench,
                                 c.lambda_force)
        if balance is not None:
            out["balance"] = balance
            out["loss"] = out["loss"] + c.lambda_balance * balance
        return out

    @torch.no_grad()
    def sample(self, latents, task_id, instr_tokens, proprio, wrench_window=None, steps=10, generator=None,
               noise=None):
        """Action chunk [B, T, A] and, for tavla, the wrench chunk [B, T, 6] (else None)."""
        c = self.config
        kv, cond, _ = self.encode(latents, task_id, instr_tokens, proprio, wrench_window)
        velocity = lambda z, a: self.velocity(z, a, kv, cond)          # noqa: E731
        shape = (proprio.shape[0], c.chunk_len, c.z_dim)
        z = euler_sample(velocity, shape, steps, generator, proprio.device, proprio.dtype, noise=noise)
        return z[..., :c.action_dim], (z[..., c.action_dim:] if c.predict_wrench else None)
