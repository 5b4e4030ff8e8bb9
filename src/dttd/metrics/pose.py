"""``PoseMetrics``: the YCB-Video / DTTD-Mobile evaluation as a torchmetrics ``Metric``.

``update`` computes ADD, ADD-S and ADD(S) of every instance right away (grouped by class, since
each class has its own model point set) and keeps the per-instance distances in ``cat`` states, so
the result is exact under DDP: ``compute`` sees every instance of every rank, and the AUCs are
computed once over the pooled instances (the "all objects" figure of the tables), not averaged
over batches or ranks. Every summary is invariant to the order of the instances.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from dttd.metrics.functional import (
    DEFAULT_CHUNK_SIZE,
    add,
    adds,
    auc,
    median,
    mspd,
    mspd_recall,
    mssd,
    mssd_recall,
    rate,
    rotation_error_deg,
    rotation_error_sym_deg,
    translation_error,
)
from dttd.metrics.vsd import VSD_TAUS, instance_vsd_recall, vsd_recall
from dttd.symmetry import ObjectInfo, object_diameter, symmetry_transforms

__all__ = ["DISTANCES", "POSE_ERRORS", "PoseMetrics", "flatten_metrics"]

# The three per-instance distances, in the order of the result keys: ADD, ADD-S (``adds``,
# nearest neighbour for every object) and ADD(S) (``add_or_adds``: ADD-S for the symmetric
# classes, ADD for the others; ``add_s`` in outputs written before the rename).
DISTANCES = ("add", "adds", "add_or_adds")
# Per-instance pose errors: rotation (degrees, geodesic: plain, minimal over the appearance
# symmetries, minimal over the shape symmetries) and translation (metres). Their medians separate
# the error sources that ADD mixes; the shape-aware one is what geometry alone can give.
POSE_ERRORS = ("rot_err", "rot_err_sym", "rot_err_shape", "trans_err")
# BOP's MSSD (metres, over the appearance symmetries) and the instance's object diameter.
SURFACE_ERRORS = ("mssd", "diameter")
# BOP's MSPD (pixels, over the appearance symmetries) and the width of the instance's image
# (pixels); NaN where the update had no camera.
PROJECTION_ERRORS = ("mspd", "image_width")
# Per-instance states: every one (n,), except "vsd", held flat (n * T,), instance-major.
_STATES = ("obj_id", *DISTANCES, *POSE_ERRORS, *SURFACE_ERRORS, *PROJECTION_ERRORS, "vsd",
           "depth_add")  # fmt: skip


def _threshold_key(threshold_m: float) -> str:
    """0.01 -> "1cm", 0.005 -> "0.5cm"."""
    cm = round(threshold_m * 100.0, 6)
    return f"{cm:g}cm"


def _mean_sorted(values: torch.Tensor) -> float:
    """Mean of the finite values (NaN if none), summed in sorted order so that the result does
    not depend on the order of the instances (identical with and without DDP)."""
    finite = values[values.isfinite()]
    if finite.numel() == 0:
        return math.nan
    return float(torch.sort(finite).values.sum() / finite.numel())


class PoseMetrics(Metric):
    """ADD, ADD-S and ADD(S) AUCs and threshold rates, pooled, per object and averaged over objects.

    Args:
        model_points: ``{class index (0-based): (M_k, 3) points}``, the full evaluation point set of
            each class (object frame, metres); ``M_k`` may differ between classes.
        symmetric_classes: class indices whose ADD(S) is ADD-S.
        object_info: ``{class index: ObjectInfo}`` (diameter, appearance and shape symmetries,
            family; :mod:`dttd.symmetry`). Classes without one get no symmetry and the diameter of
            their model points. Families give the ``per_family`` blocks.
        class_names: ``{class index: name}`` for the ``per_object`` keys (default: the index).
        thresholds: thresholds of the rate columns, metres (default 1 cm and 2 cm).
        strict: rates count ``d < threshold`` (True, the usual "< 2 cm") or ``d <= threshold``.
        max_threshold: upper end of the AUC, metres (0.1 in the YCB-Video protocol).
        adds_backend, chunk_size: passed to :func:`dttd.metrics.functional.adds`.
        with_mssd: compute BOP's scores: MSSD (``mssd_ar``) always, MSPD (``mspd_ar``) and VSD
            (``vsd_ar``) for the updates that give a camera / VSD errors, and ``bop_ar`` (their
            mean) where all three are reported. False: none of them, e.g. during training's
            validation, where MSSD's maximum over every symmetric copy is a sizeable share of a
            pass and no decision reads them.
        vsd_taus: the misalignment tolerances of the VSD errors ``update`` receives (BOP's).

    Distances are computed and stored in float64. Instances with ``valid=False`` (lost detections)
    or a non-finite predicted pose get infinite distances: they are failures, kept in every count.
    """

    is_differentiable = False
    # A block mixes accuracies and errors: each figure's direction is in dttd.metrics.spec.
    higher_is_better = None
    full_state_update = False
    # List states (``add_state(..., default=[])``; the distances' are reached by name).
    obj_id: list[torch.Tensor]
    depth_add: list[torch.Tensor]

    def __init__(
        self,
        model_points: Mapping[int, torch.Tensor],
        symmetric_classes: Sequence[int] = (),
        class_names: Mapping[int, str] | None = None,
        object_info: Mapping[int, ObjectInfo] | None = None,
        thresholds: Sequence[float] = (0.01, 0.02),
        strict: bool = True,
        max_threshold: float = 0.1,
        adds_backend: str = "auto",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        with_mssd: bool = True,
        vsd_taus: Sequence[float] = VSD_TAUS,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.with_mssd = bool(with_mssd)
        self.vsd_taus = tuple(float(x) for x in vsd_taus)
        if not model_points:
            raise ValueError("model_points is empty: give the eval point set of every class")
        self.class_indices = sorted(int(k) for k in model_points)
        for k in self.class_indices:
            pts = torch.as_tensor(model_points[k])
            if pts.ndim != 2 or pts.shape[-1] != 3 or pts.shape[0] == 0:
                raise ValueError(
                    f"model_points[{k}] must be (M, 3) with M > 0, got {tuple(pts.shape)}"
                )
            self.register_buffer(f"_points_{k}", pts.to(torch.float64), persistent=False)
        unknown = set(map(int, symmetric_classes)) - set(self.class_indices)
        if unknown:
            raise ValueError(f"symmetric_classes {sorted(unknown)} have no model points")
        self.symmetric_classes = sorted(set(map(int, symmetric_classes)))
        infos = {int(k): v for k, v in (object_info or {}).items()}
        self.families: dict[int, str] = {}
        self.diameters: dict[int, float] = {}
        for k in self.class_indices:
            info = infos.get(k)
            pts = getattr(self, f"_points_{k}")
            self.diameters[k] = info.diameter if info else object_diameter(pts.numpy())
            if info is not None and info.family:
                self.families[k] = info.family
            for kind in ("appearance", "shape"):
                sym = getattr(info, kind) if info is not None else None
                T = symmetry_transforms(sym) if sym is not None else np.eye(4)[None]
                self.register_buffer(
                    f"_{kind}_{k}", torch.as_tensor(T, dtype=torch.float64), persistent=False
                )
        self.class_names = {k: str(k) for k in self.class_indices}
        self.class_names.update({int(k): str(v) for k, v in (class_names or {}).items()})
        self.thresholds = tuple(float(t) for t in thresholds)
        self.strict = strict
        self.max_threshold = float(max_threshold)
        self.adds_backend = adds_backend
        self.chunk_size = chunk_size
        for name in _STATES:
            self.add_state(name, default=[], dist_reduce_fx="cat")
        # Every state is float64 (obj_id too: exact for class indices), so that the empty tensor
        # torchmetrics substitutes for a rank without instances has the states' dtype.
        self.set_dtype(torch.float64)

    def model_points(self, class_index: int) -> torch.Tensor:
        """The ``(M_k, 3)`` evaluation points of one class (float64, on the metric's device)."""
        if class_index not in self.class_indices:
            raise KeyError(f"class {class_index} has no model points (known: {self.class_indices})")
        return getattr(self, f"_points_{class_index}")

    def symmetries(self, class_index: int, kind: str = "appearance") -> torch.Tensor:
        """``(K, 4, 4)`` float64 symmetry transforms of one class (``appearance`` or ``shape``),
        identity first."""
        return getattr(self, f"_{kind}_{class_index}")

    def update(
        self,
        R_pred: torch.Tensor,
        t_pred: torch.Tensor,
        R_gt: torch.Tensor,
        t_gt: torch.Tensor,
        obj_id: torch.Tensor,
        depth_add: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
        K: torch.Tensor | None = None,
        image_width: torch.Tensor | None = None,
        vsd: torch.Tensor | None = None,
    ) -> None:
        """Add a batch of instances.

        Args:
            R_pred, R_gt: ``(B, 3, 3)``; t_pred, t_gt: ``(B, 3)`` metres.
            obj_id: ``(B,)`` 0-based class indices.
            depth_add: ``(B,)`` per-instance depth-ADD, metres (NaN where unknown), or None.
            valid: ``(B,)`` bool, False for a lost detection (a failure), or None (all valid).
            K: ``(B, 3, 3)`` each instance's camera, with ``image_width (B,)`` (pixels) of its
                image: gives MSPD (with ``with_mssd``). None: no MSPD for these instances.
            vsd: ``(B, T)`` each instance's VSD errors at ``vsd_taus``
                (:func:`dttd.metrics.vsd.vsd`; the metric has no images to render them), or
                None.
        """
        device = self.device
        R_pred, t_pred, R_gt, t_gt = (
            torch.as_tensor(x).detach().to(device, torch.float64)
            for x in (R_pred, t_pred, R_gt, t_gt)
        )
        obj_id = torch.as_tensor(obj_id).detach().to(device).reshape(-1).long()
        B = obj_id.numel()
        if (
            R_pred.shape != (B, 3, 3)
            or R_gt.shape != (B, 3, 3)
            or t_pred.shape != (B, 3)
            or t_gt.shape != (B, 3)
        ):
            raise ValueError(
                f"expected R (B,3,3), t (B,3) with B = {B} (from obj_id); got R_pred "
                f"{tuple(R_pred.shape)}, t_pred {tuple(t_pred.shape)}, R_gt {tuple(R_gt.shape)}, "
                f"t_gt {tuple(t_gt.shape)}"
            )
        valid = (
            torch.ones(B, dtype=torch.bool, device=device)
            if valid is None
            else torch.as_tensor(valid).to(device).reshape(-1).bool()
        )
        depth_add = (
            torch.full((B,), math.nan, dtype=torch.float64, device=device)
            if depth_add is None
            else torch.as_tensor(depth_add).detach().to(device, torch.float64).reshape(-1)
        )
        if valid.numel() != B or depth_add.numel() != B:
            raise ValueError(f"valid and depth_add must have {B} entries")
        finite_pred = R_pred.reshape(B, -1).isfinite().all(1) & t_pred.isfinite().all(1)
        ok = valid & finite_pred
        gt_finite = R_gt.reshape(B, -1).isfinite().all(1) & t_gt.isfinite().all(1)
        if bool((valid & ~gt_finite).any()):
            raise ValueError("non-finite ground-truth pose for a valid instance")

        distances = {
            name: torch.full((B,), math.inf, dtype=torch.float64, device=device)
            for name in (*DISTANCES, *POSE_ERRORS, "mssd", "mspd")
        }
        T = len(self.vsd_taus)
        camera = self.with_mssd and K is not None
        if camera:
            K = torch.as_tensor(K).detach().to(device, torch.float64).reshape(-1, 3, 3)
            if image_width is None:
                raise ValueError("K needs image_width (pixels) for MSPD's thresholds")
            width = torch.as_tensor(image_width).detach().to(device, torch.float64).reshape(-1)
            if K.shape[0] != B or width.numel() != B:
                raise ValueError(f"K and image_width must have {B} entries")
        else:
            width = torch.full((B,), math.nan, dtype=torch.float64, device=device)
            distances["mspd"][:] = math.nan
        if self.with_mssd and vsd is not None:
            vsd_e = torch.as_tensor(vsd).detach().to(device, torch.float64)
            if tuple(vsd_e.shape) != (B, T):
                raise ValueError(f"vsd must be (B={B}, T={T}), got {tuple(vsd_e.shape)}")
            vsd_e = torch.where(ok[:, None], vsd_e, torch.full_like(vsd_e, math.inf))
        else:
            vsd_e = torch.full((B, T), math.nan, dtype=torch.float64, device=device)
        diameter = torch.full((B,), math.nan, dtype=torch.float64, device=device)
        for k in obj_id.unique().tolist():
            if k in self.diameters:
                diameter[obj_id == k] = self.diameters[k]
        for k in obj_id[ok].unique().tolist():
            idx = (ok & (obj_id == k)).nonzero().squeeze(1)
            pts = self.model_points(k)
            args = (R_pred[idx], t_pred[idx], R_gt[idx], t_gt[idx], pts)
            d_add = add(*args, chunk_size=self.chunk_size)
            d_adds = adds(*args, backend=self.adds_backend, chunk_size=self.chunk_size)
            distances["add"][idx] = d_add
            distances["adds"][idx] = d_adds
            distances["add_or_adds"][idx] = d_adds if k in self.symmetric_classes else d_add
            appearance, shape = self.symmetries(k, "appearance"), self.symmetries(k, "shape")
            if self.with_mssd:
                distances["mssd"][idx] = mssd(*args, appearance, chunk_size=self.chunk_size)
            else:
                distances["mssd"][idx] = math.nan
            if camera:
                assert K is not None
                distances["mspd"][idx] = mspd(R_pred[idx], t_pred[idx], R_gt[idx], t_gt[idx],
                                              K[idx], pts, appearance, chunk_size=self.chunk_size)  # fmt: skip
            distances["rot_err_sym"][idx] = rotation_error_sym_deg(
                R_pred[idx], R_gt[idx], appearance
            )
            distances["rot_err_shape"][idx] = rotation_error_sym_deg(R_pred[idx], R_gt[idx], shape)
        distances["rot_err"][ok] = rotation_error_deg(R_pred[ok], R_gt[ok])
        distances["trans_err"][ok] = translation_error(t_pred[ok], t_gt[ok])
        distances["diameter"] = diameter
        distances["image_width"] = width
        distances["vsd"] = vsd_e.reshape(-1)
        self.obj_id.append(obj_id.to(torch.float64))
        for name in (*DISTANCES, *POSE_ERRORS, *SURFACE_ERRORS, *PROJECTION_ERRORS, "vsd"):
            getattr(self, name).append(distances[name])
        self.depth_add.append(depth_add)

    def _states(self) -> dict[str, torch.Tensor]:
        """The accumulated per-instance tensors, concatenated (as seen after a sync)."""
        out = {}
        for name in _STATES:
            value = getattr(self, name)
            if isinstance(value, list) and not value:
                value = torch.zeros(0, dtype=torch.float64, device=self.device)
            out[name] = dim_zero_cat(value)
        out["obj_id"] = out["obj_id"].long()
        out["vsd"] = out["vsd"].reshape(-1, len(self.vsd_taus))  # (n, T)
        return out

    def _block(self, states: dict[str, torch.Tensor], with_depth: bool = True) -> dict[str, float]:
        """Summary of one set of instances: AUCs, rates, count (and mean depth-ADD)."""
        block: dict[str, float] = {}
        for name in DISTANCES:
            block[f"{name}_auc"] = auc(states[name], self.max_threshold)
        for name in DISTANCES:
            for thr in self.thresholds:
                block[f"{name}_lt_{_threshold_key(thr)}"] = rate(states[name], thr, self.strict)
        for name in POSE_ERRORS:
            block[f"{name}_median"] = median(states[name])
        if self.with_mssd:
            block["mssd_ar"] = mssd_recall(states["mssd"], states["diameter"])
            # MSPD and VSD where every instance had their inputs (NaN marks an update without)
            if not bool(states["image_width"].isnan().any()):
                block["mspd_ar"] = mspd_recall(states["mspd"], states["image_width"])
            if not bool(states["vsd"].isnan().any()):
                block["vsd_ar"] = vsd_recall(states["vsd"])
            if "mspd_ar" in block and "vsd_ar" in block:
                block["bop_ar"] = (block["vsd_ar"] + block["mssd_ar"] + block["mspd_ar"]) / 3.0
        block["count"] = int(states["obj_id"].numel())
        if with_depth:
            block["depth_add"] = _mean_sorted(states["depth_add"])
        return block

    def compute(self) -> dict:
        """The nested result (docs/ARCHITECTURE.md).

        Returns:
            ``{"all": block, "mean_of_objects": block, "per_object": {name: block},
            "per_family": {family: block}}``. A block has ``add_auc, adds_auc, add_or_adds_auc``
            (0-100), ``{add,adds,add_or_adds}_lt_{1cm,2cm}`` (percent), ``rot_err_median``,
            ``rot_err_sym_median`` (appearance-symmetry-aware), ``rot_err_shape_median``
            (shape-symmetry-aware; all degrees), ``trans_err_median`` (metres), ``mssd_ar`` (BOP's
            AR_MSSD, 0-100), with cameras ``mspd_ar`` (AR_MSPD), with VSD errors ``vsd_ar``
            (AR_VSD) and with both ``bop_ar`` (BOP's AR, their mean with AR_MSSD; 0-100; none of
            the four without ``with_mssd``), failures counted as infinite errors, ``count`` and
            ``depth_add``
            (mean of the finite per-instance values, metres, NaN if none). ``all`` pools every
            instance (one AUC over all of them); ``per_object`` has the classes with at least one
            instance, in class order; ``per_family`` pools the instances of each object family
            (classes with a family only; empty without families); ``mean_of_objects`` is the
            unweighted mean over those objects of their AUCs, rates and depth-ADD (objects without
            a finite depth-ADD left out of that mean), with ``count`` = instances and
            ``num_objects`` = objects averaged.
        """
        states = self._states()
        per_object = {}
        for k in self.class_indices:
            mask = states["obj_id"] == k
            if bool(mask.any()):
                per_object[self.class_names[k]] = self._block(
                    {n: v[mask] for n, v in states.items()}
                )
        pooled = self._block(states)
        mean_of_objects: dict[str, float] = {}
        for key in pooled:
            values = [blk[key] for blk in per_object.values()]
            if key == "count":
                mean_of_objects[key] = int(sum(values))
            elif key == "depth_add":
                finite = sorted(v for v in values if math.isfinite(v))
                mean_of_objects[key] = sum(finite) / len(finite) if finite else math.nan
            else:
                mean_of_objects[key] = sum(values) / len(values) if values else math.nan
        mean_of_objects["num_objects"] = len(per_object)
        per_family = {}
        for family in sorted(set(self.families.values())):
            classes = [k for k, f in self.families.items() if f == family]
            mask = torch.isin(
                states["obj_id"], torch.tensor(classes, device=states["obj_id"].device)
            )
            if bool(mask.any()):
                per_family[family] = self._block({n: v[mask] for n, v in states.items()})
        return {
            "all": pooled,
            "mean_of_objects": mean_of_objects,
            "per_object": per_object,
            "per_family": per_family,
        }

    def per_instance(self) -> dict[str, torch.Tensor]:
        """Per-instance values of every rank (synced under DDP), for scatter plots and CSVs.

        Returns:
            ``obj_id`` (n,) int64, ``add, adds, add_or_adds, trans_err, mssd, diameter,
            depth_add`` (n,) float64 metres, ``rot_err, rot_err_sym, rot_err_shape`` (n,) degrees, ``mspd`` and
            ``image_width`` (n,) pixels, ``vsd`` (n, T) errors at ``vsd_taus`` and
            ``vsd_recall`` (n,): each instance's share of BOP's (tau, theta) pairs it passes
            (0..1; its mean over instances is AR_VSD / 100). Inf for failures; NaN where not
            computed (depth-ADD unknown, no camera or VSD for the instance). In update order, rank
            by rank.
        """
        with self.sync_context(should_sync=self._to_sync, should_unsync=True):
            out = {name: value.clone() for name, value in self._states().items()}
        out["vsd_recall"] = instance_vsd_recall(out["vsd"])
        return out

    def plot(
        self,
        ax=None,
        per_object: bool = False,
        distances: Sequence[str] = ("add", "adds"),
        num: int = 201,
        data: Mapping[str, torch.Tensor] | None = None,
    ):
        """Accuracy-threshold curves (pooled; one per object as well with ``per_object``).

        ``data``: :meth:`per_instance`'s result when the caller has it (it synchronises across
        processes, so a caller drawing on one rank only must pass what every rank gathered).

        Returns:
            ``(fig, ax)``, a matplotlib figure drawn with the Agg canvas (no display needed).
        """
        from dttd.metrics.plot import plot_accuracy_curves

        data = self.per_instance() if data is None else data
        return plot_accuracy_curves(
            {name: data[name] for name in distances},
            obj_id=data["obj_id"],
            class_names=self.class_names if per_object else None,
            max_threshold=self.max_threshold,
            num=num,
            ax=ax,
        )


def flatten_metrics(result: Mapping, prefix: str = "") -> dict[str, float]:
    """Flatten :meth:`PoseMetrics.compute`'s nested dict for logging.

    ``{"all": {"add_auc": 71.2}}`` with prefix ``"test"`` -> ``{"test/all/add_auc": 71.2}``.
    Values become floats (counts too, as Lightning loggers expect).
    """
    flat: dict[str, float] = {}
    for key, value in result.items():
        name = f"{prefix}/{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flat.update(flatten_metrics(value, name))
        else:
            flat[name] = float(value)
    return flat
