"""Motion tokens and the cross-attention fusion of image and motion (MTPose, section 3 of the paper).

For one neighbour: the flow field I_t -> I_{t+-g} becomes motion tokens aligned with the image
tokens of I_t (same patch grid, same position embedding), and ``blocks`` pre-norm cross-attention
blocks let every image token (query) gather motion (key and value), each followed by an FFN::

    m = PatchEmbed(scale * flow) + pos                      motion tokens (B, N, D)
    x = x + MHCA(LN(x), LN(m));  x = x + FFN(LN(x))         per block
    F_bar = LN(x)                                           motion-aware features (B, N, D)

Position embedding: the motion tokens share the encoder's (passed in at call time, resampled to the
grid), so image and motion tokens of one patch carry the same position code from the start and
the attention can match them without learning a second code; under FE it is frozen with the encoder.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from timm.layers import Mlp, trunc_normal_
from torch import nn


class MotionTokens(nn.Module):
    """Flow field -> motion tokens aligned with the image tokens.

    Input: flow (B, 2, H, W) float, crop px (H, W divisible by ``patch_size``); pos_embed
    (1, N, D) or (B, N, D) with N = (H/p)(W/p). The flow is multiplied by ``flow_scale`` (crop px
    -> about unit range) and embedded by a p x p, stride-p convolution.
    Output: (B, N, D), patches in row-major order like the image tokens.
    """

    def __init__(self, embed_dim: int, patch_size: int, flow_scale: float) -> None:
        super().__init__()
        self.flow_scale = flow_scale
        self.proj = nn.Conv2d(2, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, flow: torch.Tensor, pos_embed: torch.Tensor) -> torch.Tensor:
        tokens = self.proj(flow * self.flow_scale).flatten(2).transpose(1, 2)
        if tokens.shape[1:] != pos_embed.shape[1:]:
            raise ValueError(
                f"motion tokens {tuple(tokens.shape)} and position embedding {tuple(pos_embed.shape)} disagree"
            )
        return tokens + pos_embed


class CrossAttention(nn.Module):
    """Multi-head attention of queries x (B, N, D) over a context (B, M, D) -> (B, N, D)."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"attention dim {dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        batch, num_q, dim = x.shape
        head_dim = dim // self.num_heads
        q = self.q(x).view(batch, num_q, self.num_heads, head_dim).transpose(1, 2)
        k, v = self.kv(context).view(batch, -1, 2, self.num_heads, head_dim).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, N, head_dim)
        return self.proj(out.transpose(1, 2).reshape(batch, num_q, dim))


class CrossAttentionBlock(nn.Module):
    """Pre-norm cross-attention + FFN with residuals: x (B, N, D), motion (B, M, D) -> (B, N, D)."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm_query = nn.LayerNorm(dim)
        self.norm_context = nn.LayerNorm(dim)
        self.attn = CrossAttention(dim, num_heads)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, hidden_features=int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, motion: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm_query(x), self.norm_context(motion))
        return x + self.mlp(self.norm_mlp(x))


class MotionFusion(nn.Module):
    """Image tokens of I_t + the flow to one neighbour -> motion-aware tokens.

    Input: image_tokens (B, N, D); flow (B, 2, H, W) crop px, t -> neighbour; pos_embed (1, N, D),
    the encoder's position embedding on this grid. Output: (B, N, D), layer-normalised for the
    decoder (like the encoder's final norm).
    """

    def __init__(
        self, embed_dim: int, patch_size: int, flow_scale: float, blocks: int, num_heads: int, mlp_ratio: float
    ) -> None:
        super().__init__()
        if blocks < 1:
            raise ValueError(f"model.fusion.blocks = {blocks}; expected >= 1")
        self.motion_tokens = MotionTokens(embed_dim, patch_size, flow_scale)
        self.blocks = nn.ModuleList(CrossAttentionBlock(embed_dim, num_heads, mlp_ratio) for _ in range(blocks))
        self.norm = nn.LayerNorm(embed_dim)
        self.apply(_init_linear)

    def forward(self, image_tokens: torch.Tensor, flow: torch.Tensor, pos_embed: torch.Tensor) -> torch.Tensor:
        motion = self.motion_tokens(flow, pos_embed)
        if motion.shape != image_tokens.shape:
            raise ValueError(
                f"motion tokens {tuple(motion.shape)} do not align with image tokens {tuple(image_tokens.shape)}"
            )
        x = image_tokens
        for block in self.blocks:
            x = block(x, motion)
        return self.norm(x)


def _init_linear(module: nn.Module) -> None:
    """timm's ViT initialisation for linear layers: truncated normal (std 0.02), zero bias."""
    if isinstance(module, nn.Linear):
        trunc_normal_(module.weight, std=0.02)
        nn.init.zeros_(module.bias)
