"""RGB branch of DTTDNet: a dilated ResNet-18 (output stride 8), a PSP module and three bilinear
up-sampling stages back to the crop resolution (docs/REFERENCE.md section 1, step 2).

Module names follow the official release (``feats``, ``psp``, ``up_1..3``, ``final``) and, inside
``feats``, torchvision's ResNet-18 key names (``conv1``, ``bn1``, ``layer1.0.conv1``, ...,
``downsample.0/1``; no ``fc``), so ImageNet weights load from a local torchvision checkpoint.

Speed: the last up-sampling stage (3x3 conv at full crop resolution) and the final 1x1 conv are
the largest share of the branch's FLOPs, yet only the ``N`` sampled pixels are ever used. The
default :meth:`RGBEncoder.forward` evaluates those two layers exactly at the chosen pixels only
(bilinear taps gathered from the half-resolution map); :meth:`RGBEncoder.forward_dense` is the
plain dense reference with identical results.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal, cast

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["PSPModule", "RGBEncoder", "ResNet18", "UpStage", "load_imagenet_weights"]

# ImageNet statistics on the 0-1 scale (what the sample contract's ``rgb`` is normalised with).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    """ResNet basic block; ``dilation`` applies to both 3x3 convs (as in the official release)."""

    def __init__(
        self, in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1, bn: bool = True
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch) if bn else nn.Identity()
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch) if bn else nn.Identity()
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            layers: list[nn.Module] = [nn.Conv2d(in_ch, out_ch, 1, stride, bias=False)]
            if bn:
                layers.append(nn.BatchNorm2d(out_ch))
            self.downsample = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = F.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        return F.relu(out + identity, inplace=True)


class ResNet18(nn.Module):
    """ResNet-18 with output stride 8: layer3 dilated 2 and layer4 dilated 4, strides removed.

    Args:
        base_width: channels of the stem and layer1 (64 in torchvision); layers 2-4 use 2x, 4x, 8x.
        batch_norm: torchvision's BatchNorm layers. The official release (DenseFusion's ResNet)
            has none (9,600 fewer parameters at width 64; ImageNet BN statistics are then dropped).
    Input ``(B, 3, S, S)`` -> ``(B, 8 * base_width, ceil(S/8), ceil(S/8))``.
    """

    def __init__(self, base_width: int = 64, batch_norm: bool = True):
        super().__init__()
        w = base_width
        self.out_channels = 8 * w
        self.conv1 = nn.Conv2d(3, w, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(w) if batch_norm else nn.Identity()
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        # The first block of a dilated layer keeps dilation 1 (official release).
        self.layer1 = self._layer(w, w, 1, 1, batch_norm)
        self.layer2 = self._layer(w, 2 * w, 2, 1, batch_norm)
        self.layer3 = self._layer(2 * w, 4 * w, 1, 2, batch_norm)
        self.layer4 = self._layer(4 * w, 8 * w, 1, 4, batch_norm)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    @staticmethod
    def _layer(in_ch: int, out_ch: int, stride: int, dilation: int, bn: bool) -> nn.Sequential:
        return nn.Sequential(
            BasicBlock(in_ch, out_ch, stride, 1, bn), BasicBlock(out_ch, out_ch, 1, dilation, bn)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(F.relu(self.bn1(self.conv1(x)), inplace=True))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def load_imagenet_weights(resnet: ResNet18, path: str | Path) -> None:
    """Load a torchvision ResNet-18 state dict from a LOCAL file (never downloads).

    ``fc.*`` is ignored; with ``batch_norm=False`` the BatchNorm entries are ignored too (what the
    official release does). Accepts a bare state dict or one wrapped under ``"state_dict"``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: keys or shapes do not match (e.g. a ``base_width`` other than 64).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ImageNet weights not found at {path} (nothing is downloaded)")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    own = resnet.state_dict()
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    if not any(k.startswith("bn1.") for k in own):
        state = {k: v for k, v in state.items() if k in own or not _is_bn_key(k)}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise ValueError(
            f"{path}: not a torchvision ResNet-18 state dict for this encoder; "
            f"missing {missing[:6]}{'...' if len(missing) > 6 else ''}, "
            f"unexpected {unexpected[:6]}{'...' if len(unexpected) > 6 else ''}"
        )
    bad = [k for k in own if own[k].shape != state[k].shape]
    if bad:
        raise ValueError(
            f"{path}: shape mismatch for {bad[:4]} (e.g. {tuple(state[bad[0]].shape)} vs "
            f"{tuple(own[bad[0]].shape)}); ImageNet weights need base_width=64"
        )
    resnet.load_state_dict(state)


def _is_bn_key(key: str) -> bool:
    parts = key.split(".")
    return any(p.startswith("bn") for p in parts) or ".downsample.1." in key


class PSPModule(nn.Module):
    """Pyramid pooling: average-pool to each bin size, 1x1 conv, up-sample, concat, 1x1 fuse, ReLU.

    ``(B, C, h, w)`` -> ``(B, out_channels, h, w)``.
    """

    def __init__(
        self, in_channels: int, out_channels: int = 1024, bins: Sequence[int] = (1, 2, 3, 6)
    ):
        super().__init__()
        self.stages = nn.ModuleList(
            nn.Sequential(
                nn.AdaptiveAvgPool2d(b), nn.Conv2d(in_channels, in_channels, 1, bias=False)
            )
            for b in bins
        )
        self.bottleneck = nn.Conv2d(in_channels * (len(bins) + 1), out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        priors = [F.interpolate(s(x), size=size, mode="bilinear") for s in self.stages]
        return F.relu(self.bottleneck(torch.cat([*priors, x], dim=1)))


class UpStage(nn.Module):
    """Bilinear x2 up-sampling (align_corners=True, as official), 3x3 conv, PReLU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(in_channels, out_channels, 3, padding=1),
            nn.PReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)

    def at_pixels(self, x: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
        """This stage's output at given pixels only, without the full-resolution map.

        Args:
            x: ``(B, C, h, w)`` input (the output is ``(2h, 2w)``).
            choose: ``(B, N)`` int64 flat indices into the ``2h x 2w`` output.
        Returns:
            ``(B, N, C_out)``, equal to ``forward(x).flatten(2)`` gathered at ``choose``.
        """
        B, C, h, w = x.shape
        N = choose.shape[1]
        H, W = 2 * h, 2 * w
        rows_w, rows = _tap_weights(choose // W, h, H)  # (B,N,3 neighbours,3 taps), (B,N,3)
        cols_w, cols = _tap_weights(choose % W, w, W)
        flat = (rows[..., :, None] * w + cols[..., None, :]).reshape(B, N * 9)
        pix = x.permute(0, 2, 3, 1).reshape(B, h * w, C)  # free view for channels_last input
        patch = torch.gather(pix, 1, flat[..., None].expand(B, N * 9, C)).view(B * N, 9, C)
        # Bilinear weights of each of the 3x3 conv neighbours on the 3x3 low-res patch.
        interp = (rows_w[:, :, :, None, :, None] * cols_w[:, :, None, :, None, :]).reshape(
            B * N, 9, 9
        )
        neigh = torch.bmm(interp.to(patch.dtype), patch).view(B, N, 9 * C)  # (dy, dx, c) order
        conv = cast(nn.Conv2d, self.conv[1])  # (Upsample, Conv2d, PReLU)
        weight = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, 9 * C)
        return self.conv[2](F.linear(neigh, weight, conv.bias))


def _tap_weights(p: torch.Tensor, size_in: int, size_out: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Along one axis: for output coordinates ``p (B,N)`` of an align_corners x2 up-sampling,
    the interpolation weights ``(B,N,3,3)`` of the conv neighbours ``p-1, p, p+1`` (zero outside
    the map: the conv's zero padding) on three consecutive input taps, and those taps ``(B,N,3)``.
    Three taps suffice: the neighbours span ``2 (size_in-1)/(size_out-1) < 1`` input pixels.
    """
    scale = (size_in - 1) / (size_out - 1) if size_out > 1 else 0.0
    q = p[..., None] + torch.arange(-1, 2, device=p.device)  # (B,N,3)
    valid = (q >= 0) & (q < size_out)
    src = q.clamp(0, size_out - 1).to(torch.float32) * scale
    lo = src.floor()
    frac = src - lo
    lo = lo.long()
    base = lo.amin(dim=-1, keepdim=True)  # (B,N,1)
    taps = torch.arange(3, device=p.device)
    rel = (lo - base)[..., None]  # (B,N,3,1): which tap is the lower corner
    weights = (rel == taps) * (1 - frac)[..., None] + (rel + 1 == taps) * frac[..., None]
    weights = weights * valid[..., None]
    return weights, (base + taps).clamp(max=size_in - 1)


class RGBEncoder(nn.Module):
    """PSPNet-style RGB branch: per-pixel features at full crop resolution, gathered at ``choose``.

    Args:
        base_width: ResNet-18 base width (64 = the paper; e.g. 16 for a CPU preset).
        batch_norm: BatchNorm in the ResNet (torchvision); the official release has none.
        psp_bins, psp_channels: pyramid bins and the fused PSP width (1024).
        up_channels: widths of the three x2 up-sampling stages (512, 256, 256).
        dropout: channel dropout (Dropout2d) on the input of each up-sampling stage, i.e. after
            the PSP module and after up_1 and up_2 (0.3, 0.15, 0.15 as official).
        out_channels: ``d_rgb`` (256), the 1x1 conv's width.
        log_softmax: end with a LogSoftmax over channels (official quirk; off by default).
        input_scale: ``"unit"`` = the sample contract (ImageNet mean/std on the 0-1 scale);
            ``"official_255"`` converts such input to what the official code feeds its network
            (mean/std applied to 0-255 values), for weights trained by the official release.
    """

    _offset_255: torch.Tensor  # buffer

    def __init__(
        self,
        base_width: int = 64,
        batch_norm: bool = True,
        psp_bins: Sequence[int] = (1, 2, 3, 6),
        psp_channels: int = 1024,
        up_channels: Sequence[int] = (512, 256, 256),
        dropout: Sequence[float] = (0.3, 0.15, 0.15),
        out_channels: int = 256,
        log_softmax: bool = False,
        input_scale: Literal["unit", "official_255"] = "unit",
    ):
        super().__init__()
        if len(up_channels) != 3 or len(dropout) != 3:
            raise ValueError("up_channels and dropout need three entries (one per x2 stage)")
        if input_scale not in ("unit", "official_255"):
            raise ValueError(f"input_scale must be 'unit' or 'official_255', got {input_scale!r}")
        self.feats = ResNet18(base_width, batch_norm)
        self.psp = PSPModule(self.feats.out_channels, psp_channels, psp_bins)
        self.up_1 = UpStage(psp_channels, up_channels[0])
        self.up_2 = UpStage(up_channels[0], up_channels[1])
        self.up_3 = UpStage(up_channels[1], up_channels[2])
        self.final = nn.Sequential(nn.Conv2d(up_channels[2], out_channels, 1))
        self.dropout = tuple(float(p) for p in dropout)
        self.out_channels = out_channels
        self.log_softmax = log_softmax
        self.input_scale = input_scale
        mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        # official_255: x255 = 255 * x_unit + 254 * mean / std (same pixel, the other convention)
        self.register_buffer("_offset_255", (254 * mean / std).view(1, 3, 1, 1), persistent=False)

    def _half_resolution(self, rgb: torch.Tensor, with_global: bool = False):
        """Everything up to the input of ``up_3``: ``(B, 3, S, S) -> (B, C, S/2, S/2)`` (and,
        with ``with_global``, the PSP output averaged over the crop's four quadrants,
        ``(B, 4 * psp_channels)``: a global mean would lose which part of the print is where)."""
        S = rgb.shape[-1]
        if rgb.ndim != 4 or rgb.shape[1] != 3 or rgb.shape[-2] != S or S % 8:
            raise ValueError(
                f"rgb must be (B, 3, S, S) with S a multiple of 8, got {tuple(rgb.shape)}"
            )
        if self.input_scale == "official_255":
            rgb = 255 * rgb + self._offset_255.to(rgb.dtype)
        x = self.psp(self.feats(rgb))
        pooled = F.adaptive_avg_pool2d(x, 2).flatten(1) if with_global else None
        x = F.dropout2d(x, self.dropout[0], self.training)
        x = F.dropout2d(self.up_1(x), self.dropout[1], self.training)
        x = F.dropout2d(self.up_2(x), self.dropout[2], self.training)
        return (x, pooled) if with_global else x

    def _finish(self, x: torch.Tensor) -> torch.Tensor:
        return x.log_softmax(dim=-1) if self.log_softmax else x

    def forward(self, rgb: torch.Tensor, choose: torch.Tensor, with_global: bool = False):
        """``rgb (B,3,S,S)``, ``choose (B,N)`` flat pixel indices -> features ``(B, N, d_rgb)``;
        with ``with_global`` also the crop's global feature ``(B, 4 * psp_channels)`` (the
        pyramid-pooling output averaged over the four quadrants)."""
        S = rgb.shape[-1]
        if choose.ndim != 2 or choose.shape[0] != rgb.shape[0]:
            raise ValueError(f"choose must be (B, N), got {tuple(choose.shape)}")
        half = self._half_resolution(rgb, with_global)
        half, pooled = half if with_global else (half, None)
        x = self.up_3.at_pixels(half, choose.clamp(0, S * S - 1))
        final = cast(nn.Conv2d, self.final[0])
        out = self._finish(F.linear(x, final.weight.flatten(1), final.bias))
        return (out, pooled) if with_global else out

    def forward_dense(self, rgb: torch.Tensor) -> torch.Tensor:
        """The full per-pixel map ``(B, d_rgb, S, S)`` (reference path; visualisation)."""
        x = self.final(self.up_3(self._half_resolution(rgb)))
        return x.log_softmax(dim=1) if self.log_softmax else x
