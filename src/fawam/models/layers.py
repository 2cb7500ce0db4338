"""Shared transformer layers: flow-time embedding, AdaLN-Zero DiT block, final layer.

The block follows DiT (Peebles & Xie, 2023): six modulation vectors
u = (shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp) are produced from a
conditioning vector and the layer producing them is zero-initialised, so every block starts
as the identity. The paper's force offsets (Eq. u_bar = u + MLP_f(c_t), SPEC 5) are added to u
by the caller, which is why the block takes u, not the conditioning vector.
"""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def modulate(x, shift, scale):
    """x * (1 + scale) + shift; shift/scale are [B, D] (one per sample) or broadcastable to x."""
    if shift.dim() == 2:
        shift, scale = shift.unsqueeze(1), scale.unsqueeze(1)
    return x * (1 + scale) + shift


#################################################################################
#                        Embedding of the flow time alpha                       #
#################################################################################

class TimestepEmbedder(nn.Module):
    """Embeds the flow time alpha in [0, 1] (0 = noise, 1 = data) into a vector.

    alpha is multiplied by `scale` before the sinusoid so its frequencies cover the same range as
    DiT's integer timesteps in [0, 1000]; without it alpha in [0, 1] would barely move the
    low frequencies.
    """

    def __init__(self, hidden_size, frequency_size=256, scale=1000.0):
        super().__init__()
        self.frequency_size = frequency_size
        self.scale = scale
        self.mlp = nn.Sequential(
            nn.Linear(frequency_size, hidden_size),
            nn.SiLU(),
            nn.Linear(hidden_size, hidden_size),
        )

    @staticmethod
    def sinusoid(t, dim, max_period=10000.0):
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
        args = t.float()[..., None] * freqs                             # [..., half]
        emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
        if dim % 2:
            emb = torch.cat([emb, torch.zeros_like(emb[..., :1])], dim=-1)
        return emb

    def forward(self, alpha):                                           # [...] -> [..., D]
        freq = self.sinusoid(alpha * self.scale, self.frequency_size)
        return self.mlp(freq.to(self.mlp[0].weight.dtype))


#################################################################################
#                                Attention and MLP                              #
#################################################################################

class SelfAttention(nn.Module):
    def __init__(self, dim, num_heads):
        super().__init__()
        assert dim % num_heads == 0, f"dim {dim} not divisible by {num_heads} heads"
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):                                               # [B, N, D]
        B, N, D = x.shape
        qkv = self.qkv(x).view(B, N, 3, self.num_heads, D // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)                            # 3 x [B, heads, N, hd]
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(B, N, D))


class CrossAttention(nn.Module):
    """Queries from x, keys/values from a context (GE-Act: video block i's hidden state).

    Keys/values are split out (`project_context`) so a caller that reuses one context across
    many flow steps projects it once per chunk (SPEC 5: video features cached across steps).
    """

    def __init__(self, dim, context_dim, num_heads):
        super().__init__()
        assert dim % num_heads == 0, f"dim {dim} not divisible by {num_heads} heads"
        self.num_heads = num_heads
        self.norm_context = nn.LayerNorm(context_dim)  # video blocks' hidden states differ in scale
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(context_dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def project_context(self, context):                                 # [B, M, Dc]
        B, M, _ = context.shape
        D = self.q.out_features
        kv = self.kv(self.norm_context(context)).view(B, M, 2, self.num_heads, D // self.num_heads)
        k, v = kv.permute(2, 0, 3, 1, 4)                                # 2 x [B, heads, M, hd]
        return k, v

    def forward(self, x, context_kv):                                   # x [B, N, D]
        B, N, D = x.shape
        k, v = context_kv
        q = self.q(x).view(B, N, self.num_heads, D // self.num_heads).transpose(1, 2)
        out = F.scaled_dot_product_attention(q, k, v)                   # [B, heads, N, hd]
        return self.proj(out.transpose(1, 2).reshape(B, N, D))


class Mlp(nn.Module):
    def __init__(self, dim, hidden_dim):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))  # exact GELU: 5x faster than tanh on CPU


#################################################################################
#                                 Core DiT block                                #
#################################################################################

class DiTBlock(nn.Module):
    """AdaLN-Zero block: self-attention, optional cross-attention, MLP.

    `modulation(c)` returns u = the six AdaLN parameters; `forward(x, u)` applies them. The
    cross-attention sublayer is not modulated (as in PixArt-alpha); its output projection is
    zero-initialised by the owning model so the block is still the identity at init.
    """

    def __init__(self, dim, num_heads, mlp_ratio=4.0, cond_dim=None, context_dim=None):
        super().__init__()
        cond_dim = cond_dim or dim
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = SelfAttention(dim, num_heads)
        self.cross_attn = None
        if context_dim is not None:
            self.norm_cross = nn.LayerNorm(dim, eps=1e-6)
            self.cross_attn = CrossAttention(dim, context_dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim, 6 * dim))

    def modulation(self, c):                                            # [B, (N,) Dc] -> [B, (N,) 6D]
        return self.adaLN_modulation(c)

    def forward(self, x, u, context_kv=None, attn_shape=None):
        """x [B, N, D] with u [B, 6D] (one modulation per sample) or [B, N, 6D]; or any token
        layout x [B, ..., D] with u broadcastable to it (the video DiT: x [B, V, F, P, D], u per
        frame [B, 1, F, 1, 6D]), and attn_shape saying how tokens group into attention sequences."""
        if u.dim() == 2:
            u = u.unsqueeze(1)                                          # broadcast over tokens
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = u.chunk(6, dim=-1)
        h = modulate(self.norm1(x), shift_msa, scale_msa)
        h = self.attn(h.reshape(attn_shape) if attn_shape else h).view(x.shape)
        x = x + gate_msa * h
        if self.cross_attn is not None:
            assert context_kv is not None, "this block cross-attends: pass context_kv"
            x = x + self.cross_attn(self.norm_cross(x), context_kv)
        x = x + gate_mlp * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))
        return x


#################################################################################
#                                   Final layer                                 #
#################################################################################

class FinalLayer(nn.Module):
    """AdaLN (shift, scale) then a linear projection to the output channels."""

    def __init__(self, dim, out_dim, cond_dim=None):
        super().__init__()
        self.norm_final = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(dim, out_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(cond_dim or dim, 2 * dim))

    def forward(self, x, c):                                            # x [B, N, D], c [B, (N,) Dc]
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm_final(x), shift, scale))


#################################################################################
#                           Fixed sin-cos position embeddings                   #
#################################################################################

def sincos_1d(positions, dim):
    """[N] positions -> [N, dim] (half sin, half cos), as in DiT/MAE."""
    assert dim % 2 == 0
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2))
    out = positions.double()[:, None] * omega[None]                     # [N, dim/2]
    return torch.cat([torch.sin(out), torch.cos(out)], dim=1).float()


def sincos_2d(grid_h, grid_w, dim):
    """[grid_h * grid_w, dim] row-major; half of dim encodes the row, half the column."""
    assert dim % 4 == 0, "2D sin-cos embedding needs dim divisible by 4"
    rows, cols = torch.meshgrid(torch.arange(grid_h), torch.arange(grid_w), indexing="ij")
    return torch.cat([sincos_1d(rows.flatten(), dim // 2), sincos_1d(cols.flatten(), dim // 2)], dim=1)


def init_linears_(module):
    """DiT's default: xavier-uniform weights and zero biases for every Linear."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.constant_(m.bias, 0)
