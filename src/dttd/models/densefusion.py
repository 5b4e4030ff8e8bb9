"""DenseFusion (Wang et al., CVPR 2019): per-pixel dense fusion of colour and geometry.

The estimator of the official release, the paper's strongest baseline: a PSPNet on a ResNet-18
embeds every pixel of the crop in ``d_rgb = 32`` channels; the ``N`` chosen pixels' embeddings and
their 3D points each go through two 1x1 convolutions (``3 -> 64 -> 128`` for the points, ``32 ->
64 -> 128`` for the colour), the concatenated per-point features through two more (``256 -> 512 ->
1024``), whose mean over the points is the global feature. Per point, ``[colour_1, geometry_1,
colour_2, geometry_2, global]`` (128 + 256 + 1024 = 1408 channels) feeds three per-class heads
(``1408 -> 640 -> 256 -> 128``) for a quaternion, a translation offset and a confidence.

Differences from the release, none of which changes the estimator's computation:

* the PSPNet's classifier (``Linear(256, 256), Linear(256, 21)``, 71,189 parameters) is left out:
  the release builds it but never runs it, and unused parameters break DDP without
  ``find_unused_parameters``;
* the heads evaluate only each instance's class (the release computes all classes and picks one)
  and a batch may mix classes;
* the options below (off by default) add what this platform's rotation recipe uses:
  ``rotation_repr="6d"``, ``center_points`` and a symmetry head (``symmetry_copies``), so the
  comparison with DTTDNet can give both the same levers.

With ``refine_iterations = K > 0`` the release's iterative refiner
(:class:`~dttd.models.refiner.PoseRefiner`) is built beside the estimator. It is trained after
the estimator, as in the release: the callback :class:`~dttd.lit.callbacks.RefineStart` calls
:meth:`DenseFusion.start_refinement` once the mean validation ADD(S) falls below
``optim.refine_margin``; from then on the estimator is frozen (no gradients, BatchNorm and
dropout in evaluation mode), the outputs are the refined pose of every instance (the same for all
its points), and the loss is the refiner's (``refine_rot``/``refine_trans``: every iteration's
pose, :class:`~dttd.models.losses.PoseLoss`). Before that the refiner is not run.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dttd.geometry import lower_median, matrix_to_quaternion
from dttd.models.contract import select_pose
from dttd.models.heads import ClassHead, PoseHeads, SymmetryCopies
from dttd.models.refiner import PoseRefiner
from dttd.models.rgb_encoder import RGBEncoder

__all__ = ["DenseFusion"]


class DenseFusion(SymmetryCopies, nn.Module):
    """Args (defaults = the official release's estimator, ``PoseNet``):
    num_classes: number of object classes (one output set per class in each head).
    num_points: N, the configured point count (recorded; the global feature is a mean, so any
        N works).
    rgb_base_width, rgb_batch_norm, psp_bins, psp_channels, up_channels, rgb_dropout, d_rgb,
        rgb_log_softmax: the colour embedding (see :class:`~dttd.models.rgb_encoder.RGBEncoder`);
        the release: base width 64 without BatchNorm, PSP to 1024, up-sampling 256-64-64,
        channel dropout 0.3/0.15/0.15, 32 output channels through a LogSoftmax.
    point_widths: the two per-point 1x1 convolutions of each modality (64, 128).
    fusion_widths: the two 1x1 convolutions on the fused per-point features whose mean over the
        points is the global feature (512, 1024).
    head_widths: hidden widths of the three heads (640, 256, 128).
    rotation_repr: ``"quat"`` (the release) or ``"6d"`` (the output then also has ``rot``).
    center_points: the point branch sees the points minus their per-axis median (the
        translation head still adds its offsets to the raw points).
    symmetry_copies: 0 (the release) or K > 0: a symmetry head as in DTTDNet (needs
        ``rotation_repr="6d"``), classifying the copy from the PSP features pooled per crop
        quadrant and the fused features pooled over the points.
    refine_iterations: 0 (default; the paper compares without refinement) or K > 0: the
        release's iterative refiner, K iterations once started (see the module docstring).
    refine_point_widths, refine_fusion_widths, refine_head_widths: the refiner's widths (the
        release's: 64-128, 512-1024, 512-128).
    """

    refine_active: torch.Tensor

    def __init__(
        self,
        num_classes: int,
        num_points: int = 1000,
        *,
        rgb_base_width: int = 64,
        rgb_batch_norm: bool = False,
        psp_bins: Sequence[int] = (1, 2, 3, 6),
        psp_channels: int = 1024,
        up_channels: Sequence[int] = (256, 64, 64),
        rgb_dropout: Sequence[float] = (0.3, 0.15, 0.15),
        d_rgb: int = 32,
        rgb_log_softmax: bool = True,
        point_widths: Sequence[int] = (64, 128),
        fusion_widths: Sequence[int] = (512, 1024),
        head_widths: Sequence[int] = (640, 256, 128),
        rotation_repr: str = "quat",
        center_points: bool = False,
        symmetry_copies: int = 0,
        refine_iterations: int = 0,
        refine_point_widths: Sequence[int] = (64, 128),
        refine_fusion_widths: Sequence[int] = (512, 1024),
        refine_head_widths: Sequence[int] = (512, 128),
    ):
        super().__init__()
        if len(point_widths) != 2 or len(fusion_widths) != 2:
            raise ValueError(
                f"point_widths and fusion_widths need two entries each, got {list(point_widths)}, "
                f"{list(fusion_widths)}"
            )
        self.num_classes, self.num_points = num_classes, num_points
        self.reconstructs = False  # no decoder: the Chamfer loss does not apply (cdl=none)
        self.rgb = RGBEncoder(
            rgb_base_width, rgb_batch_norm, psp_bins, psp_channels, up_channels, rgb_dropout,
            d_rgb, rgb_log_softmax,
        )  # fmt: skip
        w1, w2 = (int(w) for w in point_widths)
        self.point_conv1, self.point_conv2 = nn.Linear(3, w1), nn.Linear(w1, w2)
        self.colour_conv1, self.colour_conv2 = nn.Linear(d_rgb, w1), nn.Linear(w1, w2)
        f1, f2 = (int(w) for w in fusion_widths)
        self.fusion_conv1, self.fusion_conv2 = nn.Linear(2 * w2, f1), nn.Linear(f1, f2)
        head_in = 2 * w1 + 2 * w2 + f2
        self.heads = PoseHeads(head_in, num_classes, head_widths, rotation_repr)
        self.center_points = bool(center_points)
        self._channels_last = rgb_base_width >= 8  # see DTTDNet: a torch 2.13 CPU crash at 4
        self.symmetry_copies = int(symmetry_copies)
        self.symmetry_head: nn.Module | None = None
        if self.symmetry_copies > 0:
            if rotation_repr != "6d":
                raise ValueError("symmetry_copies needs rotation_repr='6d' (matrix outputs)")
            self.symmetry_head = ClassHead(
                4 * psp_channels + 2 * head_in, num_classes, self.symmetry_copies, head_widths
            )
            self._init_symmetry_table(num_classes, self.symmetry_copies)
        if refine_iterations < 0:
            raise ValueError(f"refine_iterations must be >= 0, got {refine_iterations}")
        self.refine_iterations = int(refine_iterations)
        self.refiner: PoseRefiner | None = None
        if self.refine_iterations:
            self.refiner = PoseRefiner(
                num_classes, d_rgb, refine_point_widths, refine_fusion_widths, refine_head_widths
            )
        # Saved with the weights, so a resumed or evaluated checkpoint refines as it was trained.
        self.register_buffer("refine_active", torch.tensor(False))
        # forward reads a plain bool mirror of the buffer: a tensor's value is not known while
        # torch.export traces the graph (dttd.inference.export)
        self.refining = False
        self._register_load_state_dict_pre_hook(self._not_refining_if_absent)
        self.register_load_state_dict_post_hook(DenseFusion._mirror_refine_flag)

    @staticmethod
    def _mirror_refine_flag(module, incompatible_keys) -> None:
        module.refining = bool(module.refine_active)

    @staticmethod
    def _not_refining_if_absent(state_dict, prefix, *args) -> None:
        """Checkpoints from before the refiner existed load as not refining."""
        state_dict.setdefault(prefix + "refine_active", torch.tensor(False))

    def start_refinement(self) -> None:
        """Freeze the estimator and let the refiner take over (training and outputs)."""
        if self.refiner is None:
            raise RuntimeError("start_refinement needs a network built with refine_iterations > 0")
        self.refine_active.fill_(True)
        self.refining = True
        self.train(self.training)

    def _estimator_modules(self) -> list[nn.Module]:
        return [m for name, m in self.named_children() if name != "refiner"]

    def train(self, mode: bool = True):
        """Once refinement has started the estimator stays frozen in evaluation mode."""
        super().train(mode)
        if self.refining:
            for module in self._estimator_modules():
                module.train(False)
                for param in module.parameters():
                    param.requires_grad_(False)
        return self

    def forward(
        self, rgb: torch.Tensor, points: torch.Tensor, choose: torch.Tensor, obj_id: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Args: ``rgb (B, 3, S, S)`` (S a multiple of 8), ``points (B, N, 3)`` metres, ``choose
        (B, N)`` flat pixel indices, ``obj_id (B,)`` 0-based classes.

        Returns ``quat (B, N, 4)`` unit (w, x, y, z), ``trans (B, N, 3)`` (point + offset),
        ``conf (B, N)``; with ``rotation_repr="6d"`` also ``rot (B, N, 3, 3)``; with a symmetry
        head also ``sym_logits``, ``rot_raw``, ``trans_raw`` (see the contract).
        """
        if points.ndim != 3 or points.shape[-1] != 3 or choose.shape != points.shape[:2]:
            raise ValueError(
                f"points must be (B, N, 3) and choose (B, N), got {tuple(points.shape)}, "
                f"{tuple(choose.shape)}"
            )
        if self._channels_last:
            rgb = rgb.contiguous(memory_format=torch.channels_last)
        if self.symmetry_head is not None:
            colour, rgb_global = self.rgb(rgb, choose, with_global=True)
        else:
            colour = self.rgb(rgb, choose)
        geo_in = points - lower_median(points, 1) if self.center_points else points
        geo_1 = F.relu(self.point_conv1(geo_in))
        col_1 = F.relu(self.colour_conv1(colour.to(geo_1.dtype)))
        geo_2, col_2 = F.relu(self.point_conv2(geo_1)), F.relu(self.colour_conv2(col_1))
        fused_2 = torch.cat([geo_2, col_2], dim=-1)
        global_feat = F.relu(self.fusion_conv2(F.relu(self.fusion_conv1(fused_2)))).mean(1)
        N = points.shape[1]
        features = torch.cat(
            [geo_1, col_1, fused_2, global_feat[:, None].expand(-1, N, -1)], dim=-1
        )  # (B, N, 1408) at the release's widths
        rotation, offset, conf = self.heads(features, obj_id)
        if rotation.ndim == 4:
            out = {"quat": matrix_to_quaternion(rotation.detach()), "rot": rotation}
        else:
            out = {"quat": rotation}
        out.update(trans=points + offset, conf=conf)
        if self.symmetry_head is not None:
            pooled = torch.cat(
                [rgb_global.to(features.dtype), features.mean(1), features.amax(1)], dim=-1
            )
            logits = self.symmetry_head(pooled[:, None], obj_id)[:, 0].float()
            out.update(self._classify_copy(logits, out, obj_id))
        if self.refiner is not None and self.refining:
            out = self._refine(out, points, colour, obj_id)
        return out

    def _refine(self, out: dict, points, colour, obj_id) -> dict:
        """Every iteration's refined pose, and the last one as every point's output."""
        R, t, _ = select_pose(out)
        assert self.refiner is not None
        Rs, ts = self.refiner(points, colour.detach().float(), obj_id, R, t, self.refine_iterations)
        N = points.shape[1]
        R_last = Rs[:, -1]
        refined = {
            "rot": R_last[:, None].expand(-1, N, -1, -1),
            "trans": ts[:, -1][:, None].expand(-1, N, -1),
            "quat": matrix_to_quaternion(R_last.detach())[:, None].expand(-1, N, -1),
            "refine_rot": Rs,
            "refine_trans": ts,
        }
        # The symmetry head's raw pose is the estimator's; the refined pose is the answer.
        return {k: v for k, v in out.items() if k not in ("rot_raw", "trans_raw")} | refined

    select_pose = staticmethod(select_pose)

    @classmethod
    def config_label(cls, model_cfg) -> str:
        return "DenseFusion"
