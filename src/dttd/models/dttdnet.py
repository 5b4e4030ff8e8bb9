"""DTTDNet: RGB branch + geometry branch (+ GFF) -> modality fusion -> point-wise fusion -> heads.

Defaults are the paper's (docs/REFERENCE.md section 1) and stand here only; every width is a
keyword, so a scale preset is just settings (``conf/model/scale/dttdnet/<preset>.yaml``).
Variant ``mXpY`` = ``modality_layers=X, pointwise_layers=Y`` (``conf/model/mXpY.yaml``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from dttd.geometry import lower_median, matrix_to_quaternion
from dttd.models.contract import full_model_config, select_pose
from dttd.models.fusion import ModalityFusion, PointwiseFusion
from dttd.models.gff import GlobalFilter
from dttd.models.heads import (
    AppearanceCopyClassifier,
    ClassHead,
    PoseHeads,
    SymmetryCopies,
)
from dttd.models.point_encoder import PointAutoEncoder
from dttd.models.rgb_encoder import RGBEncoder

__all__ = ["DTTDNet", "select_pose"]

#: How a symmetry head tells the copy (``DTTDNet(copy_classifier=...)``).
COPY_CLASSIFIERS = ("pooled", "appearance")

#: Constructor arguments of earlier versions, measured and not kept, with the value that meant
#: "off": a checkpoint that recorded that value loads (the argument is dropped); one that used
#: the lever is refused, naming the commit that still has it.
RETIRED_ARGS: dict[str, tuple[object, str]] = {
    "point_moments": (False, "d59cd50"),
    "coordinate_head": (False, "d59cd50"),
    "copy_cnn_width": (0, "d59cd50"),
}
#: Retired values of kept arguments, and the commit that still has them.
RETIRED_VALUES: dict[tuple[str, object], str] = {("copy_classifier", "texture"): "d59cd50"}


def drop_retired_args(net_cfg: dict) -> dict:
    """``net_cfg`` (a model config or a checkpoint's recorded one) without the arguments this
    version no longer has, when they hold their "off" value; a ``ValueError`` naming the
    argument and the commit to use when a retired lever was on."""
    out = dict(net_cfg)
    for name, (off, commit) in RETIRED_ARGS.items():
        if name in out:
            if out[name] != off:
                raise ValueError(
                    f"model.{name}={out[name]!r}: this lever was measured, not kept, and removed "
                    f"after commit {commit}; use that commit (git checkout {commit}) for it"
                )
            del out[name]
    for (name, value), commit in RETIRED_VALUES.items():
        if out.get(name) == value:
            raise ValueError(
                f"model.{name}={value!r} was measured, not kept, and removed after commit "
                f"{commit}; use that commit (git checkout {commit}) for it"
            )
    return out


class DTTDNet(SymmetryCopies, nn.Module):
    """Args (defaults = the paper's DTTD-Mobile model, ``m8p4``):
    num_classes: number of object classes (heads have one output set per class).
    num_points: N, the configured point count (GFF filter length, decoder output size).
    modality_layers: X of ``mXpY`` (0 skips the modality-fusion stage).
    pointwise_layers: Y of ``mXpY`` (0 skips the point-wise stage; X + Y must be > 0).
    gff: geometric feature filtering on the geometry tokens.
    rgb_base_width: ResNet-18 base width (64); rgb_batch_norm: torchvision BatchNorm (True;
        the official release has none: ``False`` reproduces its structure).
    psp_bins, psp_channels, up_channels, rgb_dropout: PSP / up-sampling (see RGBEncoder).
    d_rgb: per-point RGB feature width, also the geometry latent width (official
        ``base_latent``, 256).
    rgb_log_softmax, rgb_input_scale: official quirks, off by default (see RGBEncoder).
    point_widths, point_global_width, point_code_dim, decoder_widths: PointNet auto-encoder.
    decoder: build the reconstruction decoder (needed by the Chamfer loss; True counts it
        like the official model even when no Chamfer loss is used).
    modality_d_model, modality_heads, modality_ffn: stage 1 (256, 4, 512).
    pointwise_d_model, pointwise_heads, pointwise_ffn: stage 2 (512, 8, 512).
    dropout: transformer dropout (0.1); gff_dropout: GFF dropout (0.0).
    attention_dropout: dropout on the attention weights; None = ``dropout`` (the official
        behaviour). On CPUs, SDPA has no fused kernel with attention dropout and falls back to
        materialising every (L, L) map plus a Bernoulli mask, about 10x slower at the CPU
        preset's sizes; the CPU preset therefore sets it to 0 (residual/FFN dropout stays).
    head_widths: hidden widths of the three heads (640, 256, 128).
    head_context: the pose heads also see the fused features pooled over the instance's points
        (mean and max, as DenseFusion's per-point features carry its global feature). Off in
        the paper. At CPU widths the per-point features alone did not carry a box's yaw to
        the rotation head although their pooled form does (a probe on frozen features:
        ``git show 22ade90:tools/probe_rotation_features.py``, retired).
    head_norm: standardise every channel of the pose heads' input (a BatchNorm without scale
        and shift, running statistics in evaluation) before the heads. Off in the paper, on in
        the CPU preset. The fused features' channels, their pooled maxima above all, have
        offsets and scales far from what an MLP's default initialisation expects; a probe that
        reads a box's yaw from them standardises its input (the same retired probe with ``--raw``
        without: worse; docs/results/main_job_history.md).
    rotation_repr: ``"quat"`` (the paper's quaternion) or ``"6d"`` (the continuous 6D form;
        the output then also has ``rot``).
    center_points: feed the geometry branch the points minus their per-axis median (the
        translation head still adds its offsets to the raw points). Off in the paper; the
        median, not the mean, so that background pixels in the mask (DTTD-Mobile's long depth
        tail) do not move the centre.
    symmetry_copies: 0 (the paper) or K > 0: a symmetry head. The rotation and translation
        heads then predict the pose of one fixed copy of the ground truth among the object's K
        shape-symmetric copies (the canonical one, closest to the camera axes: a target geometry
        can learn), and a per-instance classifier on the crop's colour features pooled per
        quadrant and the pooled point features says which copy that is (which the print tells). The outputs
        ``rot``/``trans`` are the raw pose composed with the inverse of the classified copy;
        ``rot_raw``/``trans_raw`` and ``sym_logits (B, K)`` are what the loss sees. The copies
        are the ``symmetry_table`` buffer ``(num_classes, K, 4, 4)``, set from the data's shape
        symmetries by :meth:`set_symmetries` and saved with the weights.
    copy_classifier: with a symmetry head, how the copy is told: ``"pooled"`` (a per-class MLP
        on the PSP features pooled per crop quadrant and the pooled point features) or ``"appearance"``
        (:class:`~dttd.models.heads.AppearanceCopyClassifier`: a per-class colour field
        fitted to the pixels at their ground-truth object coordinates, ``out["copy_fit"]``,
        and each copy scored by how well it predicts the points' colours).
    copy_points: with ``copy_classifier="appearance"``, how many of the observed points vote
        for the copy and fit the colour field (the first ``copy_points``; all when it is at least
        the point count). More points read a small print better (a marker's cap, a bottle's
        label) at a cost that grows with ``copy_points x symmetry_copies``.
    copy_fit_pose: with ``copy_classifier="appearance"``, where the colour field is fitted:
        ``"raw"`` (where the points land under the ground truth's copy of the network's raw
        pose, ``out["copy_fit"]``) or ``"gt"`` (under the ground-truth pose itself, which the
        training step passes as ``fit_pose``: ``out["appearance_fit"] (B,)``; a sharp target
        from the first step, however wrong the raw pose still is).
    copy_points_eval: with ``copy_classifier="appearance"``, how many points vote in eval mode
        (validation, test, inference); 0: ``copy_points``. At test time the vote's cost is
        small beside the training step's, and more points read the print better.
    copy_inlier_radius: with ``copy_classifier="appearance"``, > 0 (m): only the points within
        that distance of the object's model surface under the pose vote for the copy and fit the
        field (LiDAR's flying pixels and background pixels do not); 0: every voting point.
    copy_search_offset: with ``copy_classifier="appearance"``, > 0 (m): in eval mode each copy
        is scored by the best of its votes under the raw pose and under the pose shifted that
        far along each object axis (a translation a centimetre off reads another part of the
        print); ``copy_search_copies`` > 0: only that many best copies are searched.
    copy_grid_size: with ``copy_classifier="appearance"``, > 0: the colour field is a grid of
        that many cells per axis over each object's box (:mod:`dttd.models.colour_grid`),
        a table that learns each part of a print where it is seen; 0: the shared MLP field.
    copy_ray_tolerance: with ``copy_classifier="appearance"``, > 0 (m): a voting point whose
        depth puts it farther than that from the object's surface under the pose is read where
        its pixel's camera ray meets the posed surface (the depth of a thin or dark object is
        often the room behind it), in the colour field's fit and in the eval-mode vote; 0: where
        its depth puts it.
    decoder_init_scale: initial gain of the decoder's final LayerNorm (1.0 as official: the
        reconstruction starts with a spread of about 1 m against centimetre-sized objects, and
        the Chamfer term dominates the first part of training; e.g. 0.03 starts it object-sized).
    """

    def __init__(
        self,
        num_classes: int,
        num_points: int = 1000,
        modality_layers: int = 8,
        pointwise_layers: int = 4,
        gff: bool = False,
        *,
        # 1. colour branch (PSPNet on a ResNet-18): per-pixel features at the chosen pixels
        rgb_base_width: int = 64,
        rgb_batch_norm: bool = True,
        psp_bins: Sequence[int] = (1, 2, 3, 6),
        psp_channels: int = 1024,
        up_channels: Sequence[int] = (512, 256, 256),
        rgb_dropout: Sequence[float] = (0.3, 0.15, 0.15),
        d_rgb: int = 256,
        rgb_log_softmax: bool = False,
        rgb_input_scale: Literal["unit", "official_255"] = "unit",
        # 2. geometry branch (point encoder) and its reconstruction decoder (the Chamfer loss)
        point_widths: Sequence[int] = (64, 128),
        point_global_width: int = 1024,
        point_code_dim: int = 256,
        center_points: bool = False,
        decoder_widths: Sequence[int] = (512, 1024),
        decoder: bool = True,
        decoder_init_scale: float = 1.0,
        # 3. GFF (gff above) and the two fusion stages (modality_layers, pointwise_layers above)
        gff_dropout: float = 0.0,
        modality_d_model: int = 256,
        modality_heads: int = 4,
        modality_ffn: int = 512,
        pointwise_d_model: int = 512,
        pointwise_heads: int = 8,
        pointwise_ffn: int = 512,
        dropout: float = 0.1,
        attention_dropout: float | None = None,
        # 4. per-point pose heads
        head_widths: Sequence[int] = (640, 256, 128),
        head_context: bool = False,
        head_norm: bool = False,
        rotation_repr: str = "quat",
        # 5. symmetry head: the pose of a canonical copy, and which copy the print says
        symmetry_copies: int = 0,
        copy_classifier: str = "pooled",
        copy_points: int = 32,
        copy_points_eval: int = 0,
        copy_fit_pose: str = "raw",
        copy_inlier_radius: float = 0.0,
        copy_search_offset: float = 0.0,
        copy_search_copies: int = 0,
        copy_grid_size: int = 0,
        copy_ray_tolerance: float = 0.0,
    ):
        super().__init__()
        if modality_layers < 0 or pointwise_layers < 0 or modality_layers + pointwise_layers == 0:
            raise ValueError(
                f"need modality_layers, pointwise_layers >= 0 and not both 0, got {modality_layers}, {pointwise_layers}"
            )
        self.num_classes, self.num_points = num_classes, num_points
        self.modality_layers, self.pointwise_layers = modality_layers, pointwise_layers
        self.rgb = RGBEncoder(
            rgb_base_width, rgb_batch_norm, psp_bins, psp_channels, up_channels, rgb_dropout, d_rgb,
            rgb_log_softmax, rgb_input_scale,
        )  # fmt: skip
        self.reconstructs = bool(decoder)  # the contract's flag: outputs ``recon``
        self.geometry = PointAutoEncoder(
            num_points,
            point_widths,
            point_global_width,
            point_code_dim,
            d_rgb,
            decoder_widths,
            decoder,
        )
        if self.geometry.decoder is not None and decoder_init_scale != 1.0:
            with torch.no_grad():
                self.geometry.decoder.norm.weight.fill_(float(decoder_init_scale))
        self.center_points = bool(center_points)
        # torch 2.13 corrupts the heap in the backward of a channels_last strided 1x1 conv with 4
        # input channels (ResNet base width 4), so tiny test networks keep the default layout.
        self._channels_last = rgb_base_width >= 8
        self.gff = GlobalFilter(num_points, d_rgb, gff_dropout) if gff else None
        self.modality_fusion = None
        stage1 = 0
        if modality_layers:
            self.modality_fusion = ModalityFusion(
                d_rgb,
                modality_d_model,
                modality_layers,
                modality_heads,
                modality_ffn,
                dropout,
                attention_dropout,
            )
            stage1 = self.modality_fusion.out_dim
        self.pointwise_fusion = None
        head_in = stage1
        if pointwise_layers:
            self.pointwise_fusion = PointwiseFusion(
                2 * d_rgb + stage1,
                pointwise_d_model,
                pointwise_layers,
                pointwise_heads,
                pointwise_ffn,
                dropout,
                attention_dropout,
            )
            head_in += pointwise_d_model
        self.head_context = bool(head_context)
        pose_in = 3 * head_in if self.head_context else head_in
        self.head_norm = nn.BatchNorm1d(pose_in, affine=False) if head_norm else None
        self.heads = PoseHeads(pose_in, num_classes, head_widths, rotation_repr)
        self.symmetry_copies = int(symmetry_copies)
        self.symmetry_head: nn.Module | None = None
        if self.symmetry_copies > 0:
            if rotation_repr != "6d":
                raise ValueError("symmetry_copies needs rotation_repr='6d' (matrix outputs)")
            if copy_classifier not in COPY_CLASSIFIERS:
                raise ValueError(
                    f"copy_classifier must be one of {COPY_CLASSIFIERS}, got {copy_classifier!r}"
                )
            if copy_points < 1:
                raise ValueError(f"copy_points must be >= 1, got {copy_points}")
            if copy_fit_pose not in ("raw", "gt"):
                raise ValueError(f"copy_fit_pose must be 'raw' or 'gt', got {copy_fit_pose!r}")
            if copy_classifier == "appearance":
                self.symmetry_head = AppearanceCopyClassifier(
                    num_classes,
                    points=copy_points,
                    inlier_radius=copy_inlier_radius,
                    eval_points=copy_points_eval,
                    search_offset=copy_search_offset,
                    search_copies=copy_search_copies,
                    grid_size=copy_grid_size,
                    ray_tolerance=copy_ray_tolerance,
                )
            else:
                self.symmetry_head = ClassHead(
                    4 * psp_channels + 2 * head_in, num_classes, self.symmetry_copies, head_widths
                )
            self.copy_classifier = copy_classifier
            #: the module passes the ground-truth pose as ``fit_pose`` when this is True
            self.wants_fit_pose = copy_classifier == "appearance" and copy_fit_pose == "gt"
            self._init_symmetry_table(num_classes, self.symmetry_copies)

    def forward(
        self,
        rgb: torch.Tensor,
        points: torch.Tensor,
        choose: torch.Tensor,
        obj_id: torch.Tensor,
        return_attention: bool = False,
        fit_pose: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> dict[str, torch.Tensor]:
        """Args:
            rgb: ``(B, 3, S, S)`` ImageNet-normalised crop (S a multiple of 8).
            points: ``(B, N, 3)`` observed points, camera frame, metres.
            choose: ``(B, N)`` int64 flat pixel indices into the crop.
            obj_id: ``(B,)`` int64 0-based classes (may differ within the batch).
            return_attention: add ``attention``: a dict with the head-averaged attention weights
                of the LAST layer of each present stage, ``"modality" (B, 2N, 2N)`` (tokens
                ``[rgb_1..rgb_N, geo_1..geo_N]``) and ``"pointwise" (B, N, N)``.
        Returns:
            ``quat (B, N, 4)`` unit (w,x,y,z), ``trans (B, N, 3)`` absolute (point + offset),
            ``conf (B, N)``, ``recon (B, num_points, 3)`` (absent without a decoder), and with
            ``rotation_repr="6d"`` ``rot (B, N, 3, 3)`` (what the loss and ``select_pose`` use;
            ``quat`` is then derived from it, without gradient); float32.
        """
        if points.ndim != 3 or points.shape[-1] != 3 or choose.shape != points.shape[:2]:
            raise ValueError(
                f"points must be (B, N, 3) and choose (B, N), got {tuple(points.shape)}, {tuple(choose.shape)}"
            )
        if self._channels_last:
            rgb = rgb.contiguous(memory_format=torch.channels_last)  # oneDNN's fast conv layout
        if self.symmetry_head is not None and self.copy_classifier == "pooled":
            rgb_feat, rgb_global = self.rgb(rgb, choose, with_global=True)
        else:
            rgb_feat = self.rgb(rgb, choose)
        geo_in = points - lower_median(points, 1) if self.center_points else points
        geo, recon = self.geometry(geo_in)
        if self.gff is not None:
            geo = self.gff(geo)
        rgb_feat = rgb_feat.to(geo.dtype)
        attention = {}
        fused = []
        if self.modality_fusion is not None:
            cross, attention["modality"] = self.modality_fusion(rgb_feat, geo, return_attention)
            fused.append(cross)
        if self.pointwise_fusion is not None:
            tokens = torch.cat([rgb_feat, geo.to(rgb_feat.dtype), *fused], dim=-1)
            glob, attention["pointwise"] = self.pointwise_fusion(tokens, return_attention)
            fused.append(glob)
        features = torch.cat(fused, dim=-1)
        head_input = features
        if self.head_context:
            context = (features.mean(1, keepdim=True), features.amax(1, keepdim=True))
            head_input = torch.cat([features, *(c.expand_as(features) for c in context)], dim=-1)
        if self.head_norm is not None:
            head_input = self.head_norm(head_input.transpose(1, 2)).transpose(1, 2)
        rotation, offset, conf = self.heads(head_input, obj_id)
        if rotation.ndim == 4:  # a matrix head: keep the matrices, quaternions for the contract
            out = {"quat": matrix_to_quaternion(rotation.detach()), "rot": rotation}
        else:
            out = {"quat": rotation}
        out.update(trans=points + offset, conf=conf)
        if self.symmetry_head is not None and self.copy_classifier == "appearance":
            pixel = torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1))
            colours, points32 = pixel.transpose(1, 2).float(), points.float()
            R_raw, t_raw, _ = select_pose(out)
            logits, fit = self.symmetry_head(
                colours, points32, R_raw.detach().float(), t_raw.detach().float(),
                self.symmetry_table[obj_id], obj_id, self.symmetry_valid[obj_id],
            )  # fmt: skip
            out.update(self._classify_copy(logits, out, obj_id), copy_fit=fit)
            if fit_pose is not None and self.wants_fit_pose:
                assert isinstance(self.symmetry_head, AppearanceCopyClassifier)
                R_fit, t_fit = fit_pose
                out["appearance_fit"] = self.symmetry_head.fit_at(
                    colours, points32, R_fit.float(), t_fit.float(), obj_id
                )
        elif self.symmetry_head is not None:
            parts = [rgb_global.to(features.dtype), features.mean(1), features.amax(1)]
            pooled = torch.cat(parts, dim=-1)
            logits = self.symmetry_head(pooled[:, None], obj_id)[:, 0].float()  # (B, K)
            out.update(self._classify_copy(logits, out, obj_id))
        if recon is not None:
            out["recon"] = recon.float()
        if return_attention:
            out["attention"] = {k: v.float() for k, v in attention.items()}
        return out

    select_pose = staticmethod(select_pose)
    drop_retired_args = staticmethod(drop_retired_args)

    @classmethod
    def config_label(cls, model_cfg) -> str:
        """``mXpY`` (+``+GFF``) of a DTTDNet model config."""
        full = full_model_config(model_cfg)  # the constructor's defaults for what is left out
        gff = "+GFF" if full["gff"] else ""
        return f"m{full['modality_layers']}p{full['pointwise_layers']}{gff}"
