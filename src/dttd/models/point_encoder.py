"""Geometry branch of DTTDNet: a PointNet auto-encoder (docs/REFERENCE.md section 1, step 3).

Per-point layers are ``nn.Linear`` on ``(B, N, C)`` (the same parameters as the official 1x1
``Conv1d`` on ``(B, C, N)``, without the transposes).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["PointAutoEncoder", "PointDecoder", "PointEncoder"]


class PointEncoder(nn.Module):
    """PointNet encoder: 3 -> w1 -> w2 per point, concat the max-pooled w2 vector (-> 2 w2),
    per point -> ``global_width``, max-pool, linear -> ``code_dim`` (the global code).

    ``points (B, N, 3)`` -> ``(point features (B, N, 2 w2), global code (B, code_dim))``.
    """

    def __init__(
        self, widths: Sequence[int] = (64, 128), global_width: int = 1024, code_dim: int = 256
    ):
        super().__init__()
        w1, w2 = widths
        self.conv1 = nn.Linear(3, w1)
        self.conv2 = nn.Linear(w1, w2)
        self.conv3 = nn.Linear(2 * w2, global_width)
        self.fc = nn.Linear(global_width, code_dim)
        self.feature_dim = 2 * w2

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = F.relu(self.conv2(F.relu(self.conv1(points))))
        x = torch.cat([x, x.amax(dim=1, keepdim=True).expand_as(x)], dim=-1)
        code = self.fc(F.relu(self.conv3(x)).amax(dim=1))
        return x, code


class PointDecoder(nn.Module):
    """MLP ``code_dim -> widths -> 3 * num_points`` with a LayerNorm over the ``3 * num_points``
    outputs (as official), reshaped to the reconstructed set ``(B, num_points, 3)``."""

    def __init__(
        self, code_dim: int = 256, num_points: int = 1000, widths: Sequence[int] = (512, 1024)
    ):
        super().__init__()
        dims = [code_dim, *widths]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        self.out = nn.Linear(dims[-1], 3 * num_points)
        self.norm = nn.LayerNorm(3 * num_points)
        self.num_points = num_points

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        x = code
        for layer in self.hidden:
            x = F.relu(layer(x))
        return self.norm(self.out(x)).view(code.shape[0], self.num_points, 3)


class PointAutoEncoder(nn.Module):
    """Per-point geometry tokens and the reconstruction used by the Chamfer loss.

    Args:
        num_points: points the decoder reconstructs (the configured N).
        widths, global_width, code_dim: encoder widths (64, 128), 1024, 256.
        out_dim: ``d_geo``, width of the per-point latent (256).
        decoder_widths: decoder hidden widths (512, 1024).
        decoder: build the decoder. Without it there is no reconstruction (``recon`` is None) and
            no decoder parameter (e.g. for training without Chamfer loss).
    ``points (B, N, 3)`` -> ``(latent (B, N, d_geo), recon (B, num_points, 3) | None)``.
    """

    def __init__(
        self,
        num_points: int = 1000,
        widths: Sequence[int] = (64, 128),
        global_width: int = 1024,
        code_dim: int = 256,
        out_dim: int = 256,
        decoder_widths: Sequence[int] = (512, 1024),
        decoder: bool = True,
    ):
        super().__init__()
        self.encoder = PointEncoder(widths, global_width, code_dim)
        self.decoder = PointDecoder(code_dim, num_points, decoder_widths) if decoder else None
        self.ptfeat = nn.Linear(self.encoder.feature_dim + code_dim, out_dim)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        feat, code = self.encoder(points)
        latent = self.ptfeat(torch.cat([feat, code[:, None].expand(-1, feat.shape[1], -1)], dim=-1))
        recon = self.decoder(code) if self.decoder is not None else None
        return latent, recon
