"""Per-point, per-class pose heads (DTTDNet, DenseFusion) (docs/REFERENCE.md section 1, step 7).

Each head is an MLP ``in_dim -> 640 -> 256 -> 128 -> num_classes * k`` (as official). Only the
output rows of each instance's class are evaluated: the last layer's weights are gathered per
batch element, so a batch may mix classes (the official code uses the first element's class for
the whole batch). The layout of the last layer (class-major, ``class * k + j``) is the official one.

Over 500 lines, one job: what reads a pose off the fused features (the per-class heads, the
rotation forms, the symmetry copies and the copy classifiers that pick one of them); most of the
length is :class:`AppearanceCopyClassifier`, whose field, vote, fit and ray reading share its
surface and copies and are one class.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dttd.geometry import matrix_to_quaternion
from dttd.models.colour_grid import ColourGrid

__all__ = [
    "ROTATION_REPRS",
    "AppearanceCopyClassifier",
    "ClassHead",
    "PoseHeads",
    "SymmetryCopies",
    "rotation_from_6d",
]


class ClassHead(nn.Module):
    """``x (B, N, in_dim)``, ``obj_id (B,)`` -> ``(B, N, k)`` outputs of each instance's class.

    ``extra (B, E)``: per-instance features that every row also sees, as if concatenated to
    each of its N rows (``in_dim`` counts them), without materialising ``(B, N, E)``.
    """

    def __init__(
        self, in_dim: int, num_classes: int, k: int, widths: Sequence[int] = (640, 256, 128)
    ):
        super().__init__()
        dims = [in_dim, *widths]
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        self.out = nn.Linear(dims[-1], num_classes * k)
        self.num_classes, self.k = num_classes, k

    def forward(
        self, x: torch.Tensor, obj_id: torch.Tensor, extra: torch.Tensor | None = None
    ) -> torch.Tensor:
        first, *rest = self.hidden
        assert isinstance(first, nn.Linear)
        if extra is None:
            x = F.relu(first(x))
        else:
            d = x.shape[-1]
            shared = F.linear(extra, first.weight[:, d:], first.bias)  # (B, width)
            x = F.relu(F.linear(x, first.weight[:, :d]) + shared[:, None])
        for layer in rest:
            x = F.relu(layer(x))
        weight = self.out.weight.view(self.num_classes, self.k, -1)[obj_id]  # (B, k, w)
        bias = self.out.bias.view(self.num_classes, self.k)[obj_id]  # (B, k)
        return torch.baddbmm(bias[:, None, :].to(x.dtype), x, weight.transpose(1, 2).to(x.dtype))


class _CopyField(nn.Module):
    """A copy classifier's colour-field basics: Fourier features of object coordinates, and
    where each observed point lands in the object frame under each copy of a raw pose."""

    octaves: torch.Tensor

    def __init__(self, points: int, frequencies: int, length: float):
        super().__init__()
        self.points, self.length = int(points), float(length)
        self.register_buffer(
            "octaves", math.pi * 2.0 ** torch.arange(frequencies, dtype=torch.float32) / length,
            persistent=False,
        )  # fmt: skip

    def fourier(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` metres -> ``(..., 3 + 6 F)``."""
        ang = (x[..., None] * self.octaves).flatten(-2)  # (..., 3F)
        return torch.cat([x / self.length, ang.sin(), ang.cos()], dim=-1)

    @staticmethod
    def local_coordinates(points, R, t) -> torch.Tensor:
        """``points (B, N, 3)`` camera frame in the frame of the pose ``(R, t)``:
        ``R^T (x - t)`` per point, ``(B, N, 3)`` metres."""
        return (points - t[:, None]) @ R

    @staticmethod
    def under_copies(local, copies) -> torch.Tensor:
        """``local (B, N, 3)`` pose-frame points under each copy: ``S_k p + s_k``,
        ``(B, K, N, 3)`` metres."""
        S_R, S_t = copies[..., :3, :3], copies[..., :3, 3]  # (B, K, 3, 3), (B, K, 3)
        return torch.einsum("bkij,bnj->bkni", S_R, local) + S_t[:, :, None]

    @classmethod
    def object_coordinates(cls, points, R, t, copies) -> torch.Tensor:
        """``points (B, N, 3)`` camera frame under each copy ``S_k`` of ``(R, t)``:
        ``S_k R^T (x - t) + s_k``, ``(B, K, N, 3)`` metres."""
        return cls.under_copies(cls.local_coordinates(points, R, t), copies)


class AppearanceCopyClassifier(_CopyField):
    """Which shape-symmetric copy a pose is, from a colour field of each object fitted to its pixels.

    A per-class field ``f_c(x)`` predicts the (ImageNet-normalised) colour of object ``c`` at
    object coordinates ``x`` (metres). It is fitted by regression: each observed point's pixel
    colour against the field where the point lies under the ground truth's copy of the raw pose
    (``fit``, the loss's ``appearance`` term), so it learns the print from every training view
    with a dense target, whatever the classifier's decisions are. Copy ``k`` is then scored by
    how well the field, evaluated where the points land under that copy, matches their colours
    once the mean colour is removed (a brighter or darker view shifts every copy alike)::

        local_i = R^T (x_i - t),   e_ki = f_c(S_k local_i + s_k) - colour_i
        logit_k = -scale * mean_i || e_ki - mean_j e_kj ||^2,   fit_k = mean_i || e_ki ||^2

    The field has a target of its own (the pixels), not only the copy's cross-entropy.

    ``colours (B, N, 3)``, ``points (B, N, 3)`` camera frame (m), ``R (B, 3, 3)`` / ``t (B, 3)``
    the raw pose (detach it: the classifier must not move the pose), ``copies (B, K, 4, 4)``,
    ``obj_id (B,)`` -> ``(logits (B, K), fit (B, K))``. Only the first ``points`` points are
    used (the observed points are a random sample, so these are a random subset). ``length``
    (m) scales object coordinates; ``frequencies`` Fourier octaves from wavelength ``2 length``.
    ``valid (B, K)``: which copies exist (a box has 4 of the 72 a can has); the field is then
    evaluated at those only, and the others get logit and fit 0 (mask them). An export
    (``torch.export``) evaluates every copy, as data-dependent shapes do not export.

    ``eval_points`` > 0: how many points vote in eval mode (validation, test, inference,
    export); 0: ``points`` as in training.

    ``grid_size`` > 0: the field is a :class:`~dttd.models.colour_grid.ColourGrid` of that
    many cells per axis over each object's box (set by :meth:`set_surface`) instead of the
    shared MLP (``width``, ``frequencies``, ``class_dim`` then unused).

    ``search_offset`` (m) > 0, in eval mode: each copy's logit is the best of 7 votes, the raw
    pose's and the pose shifted by that distance along each object axis both ways (the vote
    reads the print where the points land, so a translation off by a centimetre reads another
    part of it; ``tools/probe_vote_translation.py``). The fit stays the raw pose's.
    ``search_copies`` > 0: only the copies with the best raw logits (that many per instance)
    are searched, the others keep their raw logit (a can has 72 copies, a box 4).

    ``inlier_radius`` (m) > 0: only the points within that distance of the object's surface
    under the pose vote and fit (the means above become means over those points). A LiDAR
    crop's points include flying pixels at the object's edges and background pixels (about a
    fifth lie over 1 cm from the surface under the ground truth on the tabletop data,
    ``tools/probe_point_outliers.py``, retired: ``git show 22ade90:tools/probe_point_outliers.py``),
    where the field extrapolates differently under each copy and the pixel is not the object's
    colour. The distance is the same under every copy
    (shape symmetries map the surface onto itself). The surface is ``surface_points`` of each
    class's model points, a buffer filled by :meth:`set_surface` (saved with the weights); a
    class without them, or an instance with no point that near, keeps all its points.

    ``ray_tolerance`` (m) > 0: a voting point farther than that outside the surface's bounding
    box under the pose is read where its pixel's camera ray meets the posed surface instead (of
    the surface points within ``ray_radius`` of the ray, the one nearest it on the layer nearest
    the camera; the one nearest the ray where none is that near), in the fit and in the
    eval-mode vote (early in training the raw pose is far off and most points would take the
    ray in the training vote: 2320 steps in the main job's 13 minutes with it, 2518 without;
    the fit is at the ground truth, where only the noisy points do). A pixel's colour is the object's whatever its
    depth says, and under DTTD-Mobile-level noise the depth of a thin or dark object is often
    the room behind it or a neighbour's (a standing marker's points mostly are): the vote then
    reads the print where the colour came from, not where the depth put it. Uses the same
    ``surface`` buffer as ``inlier_radius``.
    """

    surface: torch.Tensor
    surface_set: torch.Tensor

    def __init__(
        self,
        num_classes: int,
        width: int = 32,
        frequencies: int = 5,
        length: float = 0.1,
        points: int = 32,
        class_dim: int = 16,
        inlier_radius: float = 0.0,
        surface_points: int = 1024,
        eval_points: int = 0,
        search_offset: float = 0.0,
        search_copies: int = 0,
        grid_size: int = 0,
        ray_tolerance: float = 0.0,
        ray_radius: float = 0.005,
    ):
        super().__init__(points, frequencies, length)
        if (
            min(inlier_radius, eval_points, search_offset, search_copies, ray_tolerance) < 0
            or surface_points < 1
            or not ray_radius > 0
        ):
            raise ValueError(
                f"need inlier_radius, eval_points, search_offset, search_copies, ray_tolerance "
                f">= 0, surface_points >= 1 and ray_radius > 0, got {inlier_radius}, "
                f"{eval_points}, {search_offset}, {search_copies}, {ray_tolerance}, "
                f"{surface_points}, {ray_radius}"
            )
        self.ray_tolerance, self.ray_radius = float(ray_tolerance), float(ray_radius)
        self.search_offset, self.search_copies = float(search_offset), int(search_copies)
        self.eval_points = int(eval_points) or self.points
        self.grid: ColourGrid | None = None
        if grid_size > 0:  # a colour table per object instead of the shared MLP field
            self.grid = ColourGrid(num_classes, grid_size)
        else:
            self.embed = nn.Embedding(num_classes, class_dim)
            self.field = ClassHead(3 + 6 * frequencies + class_dim, num_classes, 3, (width, width))
        self.log_scale = nn.Parameter(torch.tensor(math.log(4.0)))
        self.inlier_radius = float(inlier_radius)
        wants_surface = self.inlier_radius > 0 or self.ray_tolerance > 0
        size = surface_points if wants_surface else 0  # no buffer weight when off
        self.register_buffer("surface", torch.zeros(num_classes, size, 3))
        self.register_buffer("surface_set", torch.zeros(num_classes, dtype=torch.bool))
        self._register_load_state_dict_pre_hook(self._keep_surface_if_absent)

    def _keep_surface_if_absent(self, state_dict, prefix, *args) -> None:
        """Checkpoints from before the surface buffer existed keep this one (empty: all points
        vote, as they were trained)."""
        for name in ("surface", "surface_set"):
            state_dict.setdefault(prefix + name, getattr(self, name).detach().clone())

    def voting_points(self) -> int:
        """How many of the first observed points vote: ``points`` in training, ``eval_points``
        in eval mode (the vote's cost matters less there than the training step's)."""
        return self.points if self.training else self.eval_points

    def set_surface(self, model_points: Mapping[int, torch.Tensor]) -> None:
        """Fill the surface buffer from ``{class: (M, 3) metres}``: ``surface_points`` of each
        class's points, evenly strided (repeated where it has fewer); left empty when
        ``inlier_radius`` and ``ray_tolerance`` are 0. A grid field takes its boxes from the same
        points."""
        if self.grid is not None:
            self.grid.set_bounds(model_points)
        C, size = self.surface.shape[:2]
        if size == 0:
            return
        with torch.no_grad():
            self.surface.zero_()
            self.surface_set.zero_()
            for c, pts in model_points.items():
                if not 0 <= int(c) < C or len(pts) == 0:
                    continue
                pts = torch.as_tensor(pts).to(self.surface)
                idx = torch.linspace(0, len(pts) - 1, size).round().long()
                self.surface[int(c)] = pts[idx]
                self.surface_set[int(c)] = True

    def inlier_weights(self, local: torch.Tensor, obj_id: torch.Tensor) -> torch.Tensor:
        """``local (B, N, 3)`` object-frame points (m) -> ``(B, N)`` weights summing to 1 per
        instance: uniform over the points within ``inlier_radius`` of the surface (all points
        where there is no surface or no such point)."""
        B, N, _ = local.shape
        if self.inlier_radius <= 0 or self.surface.shape[1] == 0:  # (the ray's surface only)
            return local.new_full((B, N), 1.0 / N)
        near = torch.cdist(local, self.surface[obj_id]).amin(-1) < self.inlier_radius
        near = near | ~self.surface_set[obj_id][:, None]
        near = torch.where(near.any(1, keepdim=True), near, torch.ones_like(near))
        w = near.to(local.dtype)
        return w / w.sum(1, keepdim=True)

    def read_along_rays(self, points, R, t, obj_id) -> torch.Tensor:
        """``points (B, N, 3)`` camera frame (m) in the frame of the pose ``(R (B, 3, 3), t (B,
        3))``, ``(B, N, 3)`` metres: ``R^T (x - t)``, except (``ray_tolerance`` > 0) that a point
        farther than the tolerance outside its class's surface's bounding box is replaced by
        where its camera ray (the camera centre through the point) meets the posed surface. No
        gradient reaches the pose through the replacement (pass a detached pose)."""
        local = self.local_coordinates(points, R, t)
        if self.ray_tolerance <= 0 or self.surface.shape[1] == 0:
            return local
        with torch.no_grad():
            surface = self.surface[obj_id]  # (B, S, 3) object frame
            lo, hi = surface.amin(1, keepdim=True), surface.amax(1, keepdim=True)  # (B, 1, 3)
            tol = self.ray_tolerance
            far = ((local < lo - tol) | (local > hi + tol)).any(-1)  # (B, N)
            far = far & self.surface_set[obj_id][:, None]
            posed = surface @ R.transpose(1, 2) + t[:, None]  # (B, S, 3) camera frame
            ray = points / points.norm(dim=-1, keepdim=True).clamp_min(1e-9)  # (B, N, 3)
            along = ray @ posed.transpose(1, 2)  # (B, N, S): each surface point's depth on the ray
            dist2 = posed.square().sum(-1)  # (B, S): its squared distance from the camera
            if torch.compiler.is_exporting():  # static shapes: every point, then the mask
                hit = self._ray_hit(along, dist2[:, None])  # (B, N)
                on_ray = surface.gather(1, hit[..., None].expand(-1, -1, 3))
                return torch.where(far[..., None], on_ray, local)
            b, n = far.nonzero(as_tuple=True)  # only the far points: their count varies
            hit = self._ray_hit(along[b, n], dist2[b])  # (M,)
        return local.index_put((b, n), surface[b, hit])

    def _ray_hit(self, along: torch.Tensor, dist2: torch.Tensor) -> torch.Tensor:
        """Which surface point a camera ray meets, from each surface point's depth along the ray
        ``along (..., S)`` and squared distance from the camera ``dist2`` (broadcast to it), m:
        of the points within ``ray_radius`` of the ray, the one nearest it on the layer nearest
        the camera (within ``ray_radius`` of the nearest's depth); where none is that near, the
        one nearest the ray. ``(...)`` int64 indices into S."""
        off2 = (dist2 - along.square()).clamp_min(0.0)  # squared distance from the ray
        near = off2 < self.ray_radius**2
        front = along.masked_fill(~near, 1e3).amin(-1, keepdim=True)  # (..., 1)
        layer = near & (along < front + self.ray_radius)
        return (off2 + (~layer).to(off2.dtype) * 1e3).argmin(-1)

    def colour_at(self, x: torch.Tensor, obj_id: torch.Tensor) -> torch.Tensor:
        """``x (B, M, 3)`` object coordinates (m) -> the field's colours ``(B, M, 3)``."""
        if self.grid is not None:
            return self.grid.colour_at(x, obj_id)
        return self.field(self.fourier(x), obj_id, extra=self.embed(obj_id))

    def forward(
        self, colours, points, R, t, copies, obj_id, valid: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        P = self.voting_points()
        colours, points = colours[:, :P], points[:, :P]
        if self.training:  # the raw pose is far off early on: most points would take the ray
            local = self.local_coordinates(points, R, t)  # (B, N, 3)
        else:
            local = self.read_along_rays(points, R, t, obj_id)
        w = self.inlier_weights(local, obj_id)[:, None, :, None]  # (B, 1, N, 1)
        logits, fit = self._vote(colours, local, w, copies, obj_id, valid)
        if self.search_offset > 0 and not self.training:
            searched = self._searched_copies(logits, valid)
            best = logits
            eye = torch.eye(3, dtype=local.dtype, device=local.device) * self.search_offset
            for shift in torch.cat([eye, -eye]):  # a pose shifted by +-offset along each axis
                shifted, _ = self._vote(colours, local - shift, w, copies, obj_id, searched)
                best = torch.maximum(best, shifted)
            logits = best if searched is None else torch.where(searched, best, logits)
        return logits, fit

    def _searched_copies(self, logits, valid) -> torch.Tensor | None:
        """``(B, K)`` bool: the copies the translation search re-scores (``valid``'s, or the
        ``search_copies`` best of them by the raw ``logits``); None: every copy (an export)."""
        if valid is None or torch.compiler.is_exporting():
            return None
        if self.search_copies <= 0 or self.search_copies >= logits.shape[1]:
            return valid
        ranked = logits.masked_fill(~valid, float("-inf")).topk(self.search_copies, dim=1)
        top = torch.zeros_like(valid).scatter(1, ranked.indices, True)
        return top & valid

    def _vote(self, colours, local, w, copies, obj_id, valid) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits and fits ``(B, K)`` of the pose-frame points ``local (B, N, 3)`` (m) with
        inlier weights ``w (B, 1, N, 1)``."""
        B, N, _ = local.shape
        K = copies.shape[1]
        if valid is None or torch.compiler.is_exporting():
            at = self.under_copies(local, copies)  # (B, K, N, 3)
            pred = self.colour_at(at.reshape(B, K * N, 3), obj_id).view(B, K, N, 3)
            err = pred - colours[:, None]
        else:
            b, k = valid.nonzero(as_tuple=True)  # (M,) the existing (instance, copy) pairs
            S = copies[b, k]  # (M, 4, 4)
            at = local[b] @ S[:, :3, :3].transpose(1, 2) + S[:, None, :3, 3]  # (M, N, 3)
            pairs_err = self.colour_at(at, obj_id[b]) - colours[b]  # (M, N, 3)
            err = pairs_err.new_zeros(B, K, N, 3).index_put((b, k), pairs_err)
        fit = (err.square() * w).sum(2).mean(-1)  # (B, K)
        centred = err - (err * w).sum(2, keepdim=True)
        return -self.log_scale.exp() * (centred.square() * w).sum(2).mean(-1), fit

    def fit_at(self, colours, points, R, t, obj_id) -> torch.Tensor:
        """The field's fit to the colours where the points lie under the pose ``(R, t)`` itself
        (e.g. the ground truth's), ``(B,)``: ``mean_i || f_c(R^T (x_i - t)) - colour_i ||^2``
        over the voting points (the inliers, with an ``inlier_radius``)."""
        P = self.voting_points()
        colours, points = colours[:, :P], points[:, :P]
        local = self.read_along_rays(points, R, t, obj_id)  # (B, N, 3)
        w = self.inlier_weights(local, obj_id)[..., None]  # (B, N, 1)
        return ((self.colour_at(local, obj_id) - colours).square() * w).sum(1).mean(-1)


def rotation_from_6d(x: torch.Tensor) -> torch.Tensor:
    """Zhou et al.'s continuous rotation representation: ``(..., 6)`` -> ``(..., 3, 3)``.

    The two 3-vectors are orthonormalised (Gram-Schmidt) into the first two columns; the third
    is their cross product.
    """
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=1e-8)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=-1)


#: Rotation outputs per class: quaternion (w,x,y,z) or the continuous 6D form.
ROTATION_REPRS = {"quat": 4, "6d": 6}


class PoseHeads(nn.Module):
    """Rotation, translation offset and confidence heads.

    ``features (B, N, in_dim)``, ``obj_id (B,)`` int64 ->
    ``(rotation, offset (B, N, 3) metres, conf (B, N) in (0, 1))`` with ``rotation`` the unit
    quaternion ``(B, N, 4)`` (w,x,y,z) for ``rotation_repr="quat"`` (the paper's) or the matrix
    ``(B, N, 3, 3)`` for ``"6d"`` (:func:`rotation_from_6d`; the last layer's bias starts at the
    identity, so every class starts from a valid rotation).
    """

    def __init__(
        self,
        in_dim: int,
        num_classes: int,
        widths: Sequence[int] = (640, 256, 128),
        rotation_repr: str = "quat",
    ):
        super().__init__()
        if rotation_repr not in ROTATION_REPRS:
            raise ValueError(
                f"rotation_repr must be one of {list(ROTATION_REPRS)}, got {rotation_repr!r}"
            )
        self.rotation_repr = rotation_repr
        self.conv_r = ClassHead(in_dim, num_classes, ROTATION_REPRS[rotation_repr], widths)
        self.conv_t = ClassHead(in_dim, num_classes, 3, widths)
        self.conv_c = ClassHead(in_dim, num_classes, 1, widths)
        self.num_classes = num_classes
        if rotation_repr == "6d":
            with torch.no_grad():
                self.conv_r.out.bias.view(num_classes, 6).copy_(
                    torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
                )

    def forward(self, features: torch.Tensor, obj_id: torch.Tensor):
        if obj_id.shape != features.shape[:1]:
            raise ValueError(
                f"obj_id must be (B,) = ({features.shape[0]},), got {tuple(obj_id.shape)}"
            )
        if (  # a data-dependent check: not in an exported graph (its callers check the ids)
            not torch.compiler.is_exporting()
            and obj_id.numel()
            and (int(obj_id.min()) < 0 or int(obj_id.max()) >= self.num_classes)
        ):
            raise ValueError(f"obj_id outside [0, {self.num_classes}): {obj_id.tolist()}")
        raw = self.conv_r(features, obj_id).float()
        if self.rotation_repr == "6d":
            rotation = rotation_from_6d(raw)
        else:
            rotation = F.normalize(raw, dim=-1, eps=1e-12)
        offset = self.conv_t(features, obj_id).float()
        conf = torch.sigmoid(self.conv_c(features, obj_id).float()).squeeze(-1)
        return rotation, offset, conf


class SymmetryCopies:
    """The copy bookkeeping of a symmetry head, shared by the networks that have one.

    A network with ``symmetry_copies = K > 0`` predicts a *raw* pose: the ground truth composed
    with one of the object's K shape-symmetric copies (the canonical one), and per instance
    ``sym_logits (B, K)`` saying which copy that is. The copies are the ``symmetry_table`` buffer
    ``(num_classes, K, 4, 4)`` (identity first) with ``symmetry_valid (num_classes, K)``, filled
    from the data by :meth:`set_symmetries` and saved with the weights.

    Which copy is reported (``copy_decision``, an attribute of the network, not a config key):
    ``"argmax"`` (default), the most probable copy; ``"expected_add"``, the copy of least ADD
    expected under the classifier's softmax, ``argmin_k sum_j p_j cost[k, j]``, with
    ``symmetry_cost (num_classes, K, K)`` the mean distance (metres) between the object's points
    under copies k and j (set from the data, saved with the weights; a class without one falls
    back to the argmax), so that copies which agree on what matters for ADD (a marker's ends,
    whatever its roll) count together. Measured on the main job's checkpoint it is not better
    (``tools/copy_decision.py``, retired: ``git show 22ade90:tools/copy_decision.py``; ADD AUC
    55.46 against 55.93), hence not the default.
    """

    symmetry_table: torch.Tensor
    symmetry_valid: torch.Tensor
    symmetry_cost: torch.Tensor
    symmetry_copies: int
    symmetry_head: nn.Module | None
    num_classes: int
    copy_decision: str = "argmax"
    register_buffer: Callable[..., None]  # nn.Module's, in the class this is mixed into
    _register_load_state_dict_pre_hook: Callable[..., Any]

    def _init_symmetry_table(self, num_classes: int, copies: int) -> None:
        eye = torch.eye(4).expand(num_classes, copies, 4, 4).clone()
        self.register_buffer("symmetry_table", eye)
        valid = torch.zeros(num_classes, copies, dtype=torch.bool)
        valid[:, 0] = True
        self.register_buffer("symmetry_valid", valid)
        self.register_buffer("symmetry_cost", torch.zeros(num_classes, copies, copies))
        self._register_load_state_dict_pre_hook(self._keep_cost_if_absent)

    def _keep_cost_if_absent(self, state_dict, prefix, *args) -> None:
        """Checkpoints from before ``symmetry_cost`` existed keep the one set from the data."""
        state_dict.setdefault(prefix + "symmetry_cost", self.symmetry_cost.detach().clone())

    def set_symmetries(
        self,
        table: torch.Tensor,
        counts: torch.Tensor,
        model_points: Mapping[int, torch.Tensor] | None = None,
        max_points: int = 500,
    ) -> None:
        """Fill the symmetry head's copies: ``table (num_classes, K', 4, 4)`` (identity first,
        padding after ``counts (num_classes,)`` copies) with ``K' <= symmetry_copies``, and from
        ``model_points`` ``{class: (M, 3) metres}`` (at most ``max_points`` of each, evenly
        strided) the copies' distance table ``symmetry_cost`` (classes left out: none, so the
        argmax) and an appearance copy classifier's surface (:meth:`AppearanceCopyClassifier.set_surface`)."""
        if self.symmetry_head is None:
            raise RuntimeError("set_symmetries needs a network built with symmetry_copies > 0")
        C, K = table.shape[:2]
        if C != self.num_classes or K > self.symmetry_copies:
            raise ValueError(
                f"symmetry table {tuple(table.shape)} does not fit {self.num_classes} classes x "
                f"{self.symmetry_copies} copies: raise model.symmetry_copies to {K}"
            )
        with torch.no_grad():
            table, counts = table.clone(), counts.clone()  # they may be this net's own buffers
            self.symmetry_table.copy_(torch.eye(4).expand_as(self.symmetry_table))
            self.symmetry_table[:, :K] = table.to(self.symmetry_table)
            k = torch.arange(self.symmetry_copies, device=counts.device)
            self.symmetry_valid.copy_(k[None] < counts[:, None].clamp_min(1))
            self.symmetry_cost.zero_()
            set_surface = getattr(self.symmetry_head, "set_surface", None)
            if set_surface is not None:
                set_surface(model_points or {})
            for c, pts in (model_points or {}).items():
                if not 0 <= int(c) < C:
                    continue
                pts = torch.as_tensor(pts)
                pts = pts[:: -(-len(pts) // max_points)].to(self.symmetry_table)  # (M, 3)
                T = self.symmetry_table[int(c)]  # (K, 4, 4)
                moved = pts @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]  # (K, M, 3)
                cost = (moved[:, None] - moved[None]).norm(dim=-1).mean(-1)  # (K, K)
                self.symmetry_cost[int(c)] = cost

    def _classify_copy(self, logits: torch.Tensor, out: dict, obj_id: torch.Tensor) -> dict:
        """The raw pose ``(R, t)`` matches the ground truth's copy ``(R_gt S_R, t_gt + R_gt S_t)``
        of the classified ``S``, so the ground truth is ``(R S_R^T, t - R S_R^T S_t)``."""
        valid = self.symmetry_valid[obj_id]
        logits = logits.masked_fill(~valid, -1e4)  # (B, K)
        k = logits.argmax(dim=-1)  # (B,)
        if self.copy_decision == "expected_add":
            cost = self.symmetry_cost[obj_id].to(logits.dtype)  # (B, K, K)
            expected = torch.einsum("bj,bkj->bk", logits.detach().softmax(-1), cost)
            least = expected.masked_fill(~valid, torch.inf).argmin(dim=-1)
            k = torch.where(cost.flatten(1).amax(1) > 0, least, k)
        elif self.copy_decision != "argmax":
            raise ValueError(
                f"copy_decision must be expected_add or argmax, got {self.copy_decision!r}"
            )
        S = self.symmetry_table[obj_id, k][:, None]  # (B, 1, 4, 4), the same for every point
        R_raw, t_raw = out["rot"], out["trans"]
        R = R_raw @ S[..., :3, :3].transpose(-1, -2).to(R_raw.dtype)
        t = t_raw - (R @ S[..., :3, 3:].to(R.dtype)).squeeze(-1)
        return {"sym_logits": logits, "rot_raw": R_raw, "trans_raw": t_raw, "rot": R,
                "trans": t, "quat": matrix_to_quaternion(R.detach())}  # fmt: skip
