"""The two fusion stages of DTTDNet (docs/REFERENCE.md section 1, steps 5-6).

:class:`EncoderLayer` is a post-norm transformer encoder layer (GELU, dropout) with the exact
parameters and state-dict names of ``nn.TransformerEncoderLayer(batch_first=True)``, built on
``F.scaled_dot_product_attention`` so that training with attention dropout stays on the fused
kernel (``nn.TransformerEncoderLayer`` drops to its slow path whenever it trains).

Each stage is a :class:`TransformerStack`: a per-token linear projection, the layers, and a final
LayerNorm (the official ``BaseFormer``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["EncoderLayer", "ModalityFusion", "PointwiseFusion", "SelfAttention", "TransformerStack"]


class SelfAttention(nn.Module):
    """Multi-head self-attention with ``nn.MultiheadAttention``'s packed parameters
    (``in_proj_weight (3d, d)``, ``in_proj_bias``, ``out_proj``)."""

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model {d_model} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(
        self, x: torch.Tensor, need_weights: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``x (B, L, d)`` -> ``(out (B, L, d), head-averaged attention (B, L, L) | None)``."""
        B, L, d = x.shape
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias)
        q, k, v = qkv.view(B, L, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        p = self.dropout if self.training else 0.0
        weights = None
        if need_weights:  # explicit path: the weights are wanted (analysis, not training speed)
            attn = (q @ k.transpose(-1, -2) * q.shape[-1] ** -0.5).softmax(dim=-1)
            weights = attn.mean(dim=1)
            out = F.dropout(attn, p, self.training) @ v
        else:
            out = F.scaled_dot_product_attention(q, k, v, dropout_p=p)
        return self.out_proj(out.transpose(1, 2).reshape(B, L, d)), weights


class EncoderLayer(nn.Module):
    """Post-norm encoder layer: ``x = norm1(x + drop(attn(x)))``, ``x = norm2(x + drop(ffn(x)))``."""

    def __init__(
        self,
        d_model: int,
        num_heads: int,
        ffn_dim: int,
        dropout: float = 0.1,
        eps: float = 1e-5,
        attention_dropout: float | None = None,
    ):
        super().__init__()
        # nn.TransformerEncoderLayer uses one rate for both; None keeps that behaviour.
        attn_p = dropout if attention_dropout is None else attention_dropout
        self.self_attn = SelfAttention(d_model, num_heads, attn_p)
        self.linear1 = nn.Linear(d_model, ffn_dim)
        self.linear2 = nn.Linear(ffn_dim, d_model)
        self.norm1 = nn.LayerNorm(d_model, eps=eps)
        self.norm2 = nn.LayerNorm(d_model, eps=eps)
        self.dropout = dropout

    def forward(
        self, x: torch.Tensor, need_weights: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        p, train = self.dropout, self.training
        a, weights = self.self_attn(x, need_weights)
        x = self.norm1(x + F.dropout(a, p, train))
        h = F.dropout(F.gelu(self.linear1(x)), p, train)
        return self.norm2(x + F.dropout(self.linear2(h), p, train)), weights


class TransformerStack(nn.Module):
    """Projection ``in_dim -> d_model``, ``num_layers`` encoder layers, final LayerNorm.

    ``(B, L, in_dim)`` -> ``((B, L, d_model), last layer's head-averaged attention (B, L, L) | None)``.
    """

    def __init__(
        self,
        in_dim: int,
        d_model: int,
        num_layers: int,
        num_heads: int,
        ffn_dim: int,
        dropout: float = 0.1,
        attention_dropout: float | None = None,
    ):
        super().__init__()
        self.linear_projection = nn.Linear(in_dim, d_model)
        self.layers = nn.ModuleList(
            EncoderLayer(d_model, num_heads, ffn_dim, dropout, attention_dropout=attention_dropout)
            for _ in range(num_layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(
        self, x: torch.Tensor, return_attention: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        x = self.linear_projection(x)
        weights = None
        for i, layer in enumerate(self.layers):
            x, weights = layer(x, need_weights=return_attention and i == len(self.layers) - 1)
        return self.norm(x), weights


class ModalityFusion(nn.Module):
    """Stage 1: RGB and geometry tokens (one shared projection, as official) form one sequence of
    2N tokens ``[rgb_1..rgb_N, geo_1..geo_N]`` (no positional encoding); the output is reshaped so
    that point i gets its RGB-side and geometry-side outputs side by side.

    ``rgb, geo (B, N, d_in)`` -> ``((B, N, 2 d_model), attention (B, 2N, 2N) | None)``.
    """

    def __init__(
        self,
        d_in: int = 256,
        d_model: int = 256,
        num_layers: int = 8,
        num_heads: int = 4,
        ffn_dim: int = 512,
        dropout: float = 0.1,
        attention_dropout: float | None = None,
    ):
        super().__init__()
        self.stack = TransformerStack(
            d_in, d_model, num_layers, num_heads, ffn_dim, dropout, attention_dropout
        )
        self.out_dim = 2 * d_model

    def forward(self, rgb: torch.Tensor, geo: torch.Tensor, return_attention: bool = False):
        B, N, _ = rgb.shape
        y, attn = self.stack(torch.cat([rgb, geo], dim=1), return_attention)
        return y.view(B, 2, N, -1).transpose(1, 2).reshape(B, N, self.out_dim), attn


class PointwiseFusion(nn.Module):
    """Stage 2: per point ``concat(rgb, geo[, stage-1])`` -> ``d_model`` tokens -> encoder.

    ``(B, N, in_dim)`` -> ``((B, N, d_model), attention (B, N, N) | None)``.
    """

    def __init__(
        self,
        in_dim: int = 1024,
        d_model: int = 512,
        num_layers: int = 4,
        num_heads: int = 8,
        ffn_dim: int = 512,
        dropout: float = 0.1,
        attention_dropout: float | None = None,
    ):
        super().__init__()
        self.stack = TransformerStack(
            in_dim, d_model, num_layers, num_heads, ffn_dim, dropout, attention_dropout
        )
        self.out_dim = d_model

    def forward(self, x: torch.Tensor, return_attention: bool = False):
        return self.stack(x, return_attention)
