"""BOP in the test stage: each test frame's camera and depth image, the MSPD and VSD inputs of
:class:`~dttd.metrics.PoseMetrics`, and the results file in the BOP 2019 format
(docs/BOP_SCORES.md).

``<run>/<stage>/bop/<method>_<dataset>-<split>[-<set>].csv`` (``stage`` = ``test`` or
``test_<set>``): header ``scene_id,im_id,obj_id,score,R,t,time``; one line per tested instance
with a finite pose (an instance without one is, for the BOP toolkit, an instance without an
estimate: wrong); ``R`` the nine entries row-major and ``t`` in millimetres, separated by
spaces; ``obj_id`` the BOP id (the 0-based class index + 1, the id on disk); ``score`` the
network's confidence in the pose; ``time`` the seconds per image (the batch's forward pass and
pose selection, shared equally among its instances and summed over the image's instances; data
loading excluded). Beside it, ``frame_ids.json`` maps every frame id to its
``[scene_id, im_id]``.

Scene and image ids (:func:`bop_frame_ids`): a sample that carries ``scene_id`` and ``im_id``
(the BOP source) gives them. Otherwise they come from the frame id
``<scene key>/<image>``: ``im_id`` = the image's number (``00042`` -> 42), ``scene_id`` = the
last number in the scene key (``scene38/data`` -> 38, ``data/0048`` -> 48) or 0 without one
(``synthetic_test/data``). Where that would give two frames one id pair, or an image is not a
number, every frame of the set is numbered instead: scene keys in sorted order from 1, images
in sorted order within their scene from 0; ``frame_ids.json`` records which rule applied.

The camera and the full depth image of a frame come from the test set's dataset: its
``frame_depth(frame) -> (H, W) metres`` where a format provides one, otherwise the instance's
own crop reader asked for the whole image (every :class:`~dttd.data.instances.InstanceDataset`
reads its crop by slicing the decoded image with the record's box).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Subset

from dttd.metrics.render import point_normals, splat_radius
from dttd.metrics.vsd import vsd
from dttd.utils.io import atomic_write_text

__all__ = [
    "BOP_HEADER",
    "SOURCE_NAMES",
    "BopExport",
    "BopRow",
    "BopTestRecorder",
    "ClassModel",
    "FrameSource",
    "bop_frame_ids",
    "bop_name",
    "frame_inputs",
    "method_name",
    "result_filename",
    "results_name",
    "write_bop_results",
]

#: The header line of a BOP 2019 results file (bop_toolkit ``inout.save_bop_results``).
BOP_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
#: A box that holds any image: the crop readers slice with it and get the whole image.
_WHOLE_IMAGE = (0, 2**31 - 1, 0, 2**31 - 1)
#: The BOP names of the platform's data sources (``dttd.data.sources``).
SOURCE_NAMES = {"synthetic": "synthetic", "dttd_mobile": "dttdmobile", "ycb_video": "ycbv"}


# --------------------------------------------------------------------------------------------
# Names and ids
# --------------------------------------------------------------------------------------------
def bop_name(text: str, *, dashes: bool = False) -> str:
    """``text`` as a part of a BOP results file name: lower case letters and digits, and (with
    ``dashes``, the method's part) single dashes for every other run of characters. BOP splits
    the name at ``_`` (method from dataset) and ``-`` (dataset, split, split type)."""
    out = re.sub(r"[^a-z0-9]+", "-" if dashes else "", text.lower()).strip("-")
    if not out:
        raise ValueError(f"{text!r} has no letter or digit for a BOP file name")
    return out


def result_filename(method: str, dataset: str, split: str, split_type: str | None = None) -> str:
    """``<method>_<dataset>-<split>[-<split_type>].csv``, each part made safe by
    :func:`bop_name` (``"DTTDNet-m2p1"``, ``"synthetic"``, ``"test"`` ->
    ``dttdnet-m2p1_synthetic-test.csv``)."""
    parts = [bop_name(dataset), bop_name(split)]
    if split_type:
        parts.append(bop_name(split_type))
    return f"{bop_name(method, dashes=True)}_{'-'.join(parts)}.csv"


def _parsed_id(frame: str) -> tuple[str, int | None, int | None]:
    """``frame`` -> (scene key, scene id or None, image id or None) by the parsing rule."""
    scene, _, image = frame.rstrip("/").rpartition("/")
    im_id = int(image) if image.isdigit() else None
    numbers = re.findall(r"\d+", scene)
    return scene, int(numbers[-1]) if numbers else 0, im_id


def bop_frame_ids(
    frames: Sequence[str], given: Sequence[tuple[int, int] | None] | None = None
) -> tuple[dict[str, tuple[int, int]], str]:
    """BOP ``(scene_id, im_id)`` of every distinct frame id (see the module docstring).

    Args:
        frames: frame ids (repeats allowed: one per instance).
        given: per entry of ``frames``, the ids the sample carried, or None.
    Returns:
        ``({frame: (scene_id, im_id)}, rule)``, rule ``"sample"``, ``"parsed"`` or
        ``"enumerated"``.
    Raises:
        ValueError: the samples carry ids for some instances only, or give one frame two id
            pairs or two frames one pair.
    """
    distinct = sorted(set(frames))
    if given is not None and any(g is not None for g in given):
        if len(given) != len(frames) or any(g is None for g in given):
            raise ValueError("some samples carry scene_id / im_id and others do not")
        ids: dict[str, tuple[int, int]] = {}
        for frame, g in zip(frames, given, strict=True):
            pair = (int(g[0]), int(g[1]))  # type: ignore[index]
            if ids.setdefault(frame, pair) != pair:
                raise ValueError(f"frame {frame!r} carries two id pairs: {ids[frame]} and {pair}")
        _check_unique(ids)
        return ids, "sample"
    parsed = {f: _parsed_id(f) for f in distinct}
    scene_of: dict[int, str] = {}
    clash = any(p[2] is None for p in parsed.values())
    for scene, scene_id, _ in parsed.values():
        assert scene_id is not None
        clash |= scene_of.setdefault(scene_id, scene) != scene
    if not clash:
        ids = {f: (int(p[1]), int(p[2])) for f, p in parsed.items()}  # type: ignore[arg-type]
        clash = len(set(ids.values())) != len(ids)
        if not clash:
            return ids, "parsed"
    scenes = sorted({p[0] for p in parsed.values()})
    scene_ids = {s: i + 1 for i, s in enumerate(scenes)}
    counters = dict.fromkeys(scenes, 0)
    ids = {}
    for f in distinct:  # sorted: images in sorted order within each scene
        scene = parsed[f][0]
        ids[f] = (scene_ids[scene], counters[scene])
        counters[scene] += 1
    return ids, "enumerated"


def _check_unique(ids: Mapping[str, tuple[int, int]]) -> None:
    seen: dict[tuple[int, int], str] = {}
    for frame, pair in ids.items():
        other = seen.setdefault(pair, frame)
        if other != frame:
            raise ValueError(f"frames {other!r} and {frame!r} carry the same ids {pair}")


# --------------------------------------------------------------------------------------------
# The results file
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BopRow:
    """One estimate: ``R`` nine floats row-major, ``t_mm`` three floats (millimetres),
    ``time`` seconds per image (-1: unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: tuple[float, ...]
    t_mm: tuple[float, ...]
    time: float


def _num(x: float) -> str:
    """A float as Python writes it (the shortest text that reads back the same float64)."""
    return repr(float(x))


def write_bop_results(path: str | os.PathLike, rows: Sequence[BopRow]) -> Path:
    """Write ``rows`` as a BOP 2019 results file (:data:`BOP_HEADER`, one line per row, as
    bop_toolkit's ``inout.save_bop_results`` writes them); checks each row's shape and values."""
    lines = [BOP_HEADER]
    for r in rows:
        if len(r.R) != 9 or len(r.t_mm) != 3:
            raise ValueError(f"a BOP row needs R with 9 and t with 3 values: {r}")
        if not all(math.isfinite(v) for v in (*r.R, *r.t_mm, r.score, r.time)):
            raise ValueError(f"a BOP row must be finite: {r}")
        lines.append(
            f"{int(r.scene_id)},{int(r.im_id)},{int(r.obj_id)},{_num(r.score)},"
            f"{' '.join(map(_num, r.R))},{' '.join(map(_num, r.t_mm))},{_num(r.time)}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


@dataclass
class BopExport:
    """What the test stage hands the writer: the file name (:func:`result_filename`) and, per
    tested instance in ``per_instance`` order, its frame, class index, pose (``poses (n, 12)``:
    ``R`` row-major, ``t`` metres) and :meth:`BopTestRecorder.rows` entry."""

    filename: str
    frames: Sequence[str]
    obj_id: Sequence[int]
    poses: torch.Tensor
    instances: Sequence[tuple]

    def rows(self) -> tuple[list[BopRow], dict[str, tuple[int, int]], str]:
        """The file's rows (instances with a finite pose, in order), the frames' ids and the
        rule that gave them (:func:`bop_frame_ids`)."""
        n = len(self.frames)
        if not (len(self.obj_id) == len(self.poses) == len(self.instances) == n):
            raise ValueError(
                f"BOP export: {n} frames, {len(self.obj_id)} classes, {len(self.poses)} poses, "
                f"{len(self.instances)} instances"
            )
        ids, rule = bop_frame_ids(self.frames, [inst[0] for inst in self.instances])
        per_image: dict[tuple[int, int], float] = {}
        for frame, inst in zip(self.frames, self.instances, strict=True):
            per_image[ids[frame]] = per_image.get(ids[frame], 0.0) + float(inst[2])
        rows = []
        for frame, cls, pose_t, (_, score, _, valid) in zip(
            self.frames, self.obj_id, self.poses, self.instances, strict=True
        ):
            pose = [float(v) for v in pose_t.tolist()]
            if not valid or not all(math.isfinite(v) for v in pose):
                continue  # no estimate
            scene_id, im_id = ids[frame]
            rows.append(BopRow(scene_id, im_id, int(cls) + 1,
                               float(score) if math.isfinite(score) else 0.0, tuple(pose[:9]),
                               tuple(1000.0 * v for v in pose[9:]), per_image[ids[frame]]))  # fmt: skip
        return rows, ids, rule

    def write(self, out_dir: str | os.PathLike) -> dict[str, Path]:
        """``out_dir/bop/<filename>`` and ``out_dir/bop/frame_ids.json``; their paths."""
        rows, ids, rule = self.rows()
        out = Path(out_dir) / "bop"
        paths = {"bop_results": write_bop_results(out / self.filename, rows)}
        paths["bop_frame_ids"] = out / "frame_ids.json"
        mapping = {"rule": rule, "frames": {f: list(p) for f, p in sorted(ids.items())}}
        atomic_write_text(paths["bop_frame_ids"], json.dumps(mapping, indent=1) + "\n")
        return paths


def method_name(net_cfg: Mapping[str, Any]) -> str:
    """The BOP method name of a network config: its class and label (``DTTDNet`` ``m2p1+GFF``
    -> ``dttdnet-m2p1-gff``; ``DenseFusion`` -> ``densefusion``)."""
    from dttd.models.contract import model_class, model_label

    label = model_label(net_cfg)
    try:
        family = model_class(net_cfg).__name__
    except Exception:  # an unimportable target: its label alone
        family = label
    name = family if label == family else f"{family}-{label}"
    return bop_name(name, dashes=True)


def results_name(net_cfg: Mapping[str, Any], datamodule: Any, set_name: str | None) -> str:
    """The results file name of one test set (:func:`result_filename`).

    Method: :func:`method_name`. Dataset: the data module's ``bop_dataset`` where it has one;
    for the BOP source the name of its root folder (``.../bop/ycbv`` -> ``ycbv``); otherwise
    the source's BOP name (:data:`SOURCE_NAMES`: ``synthetic``, ``dttdmobile``, ``ycbv``).
    Split: ``test``, except for the BOP source: its test split's folder, whose ``_`` becomes
    BOP's split-type separator (``test_primesense`` -> ``test-primesense``). An extra test set
    (``data.extra_sets``) adds its name as the last part (``low_noise`` -> ``-lownoise``).
    """
    source = str(getattr(datamodule, "source", "dataset"))
    explicit = getattr(datamodule, "bop_dataset", None)
    root = getattr(datamodule, "root", None)
    split, split_type = "test", None
    if explicit:
        dataset = str(explicit)
    elif source == "bop" and root is not None:
        dataset = Path(root).name
    else:
        dataset = SOURCE_NAMES.get(source, source)
    if source == "bop":
        test_split = str(getattr(datamodule, "splits", {}).get("test") or "test")
        split, _, split_type = Path(test_split).name.partition("_")
    parts = [p for p in (split_type, set_name) if p]
    return result_filename(method_name(net_cfg), dataset, split, "".join(parts) or None)


# --------------------------------------------------------------------------------------------
# Cameras and depth images of the test frames
# --------------------------------------------------------------------------------------------
class FrameSource:
    """The camera of each instance and the full depth image of each frame of one test set.

    Args:
        dataset: the set's dataset (an ``InstanceDataset``, or a ``Subset`` of one): its
            ``records`` (``frame``, ``obj_id``, ``K``, ``t``) and its crop reader.
        cache: depth images kept (the test loader visits a frame's instances in a row).
    """

    def __init__(self, dataset: Any, cache: int = 8) -> None:
        while isinstance(dataset, Subset):
            dataset = dataset.dataset
        records = getattr(dataset, "records", None)
        if records is None:
            raise TypeError(f"{type(dataset).__name__} has no instance records to read cameras")
        self.dataset = dataset
        self._by_key: dict[tuple[str, int], list[Any]] = {}
        for rec in records:
            self._by_key.setdefault((rec.frame, int(rec.obj_id)), []).append(rec)
        self._depths: OrderedDict[str, torch.Tensor] = OrderedDict()
        self._cache = cache

    def record(self, frame: str, obj_id: int, t: torch.Tensor) -> Any:
        """The record of the instance of ``obj_id`` in ``frame`` (the one whose ground-truth
        translation is nearest ``t (3,)`` where the frame has several)."""
        found = self._by_key.get((frame, int(obj_id)))
        if not found:
            raise KeyError(f"the test set has no instance of class {obj_id} in frame {frame!r}")
        if len(found) == 1:
            return found[0]
        gaps = [float((torch.as_tensor(r.t, dtype=torch.float64) - t.double().cpu()).norm())
                for r in found]  # fmt: skip
        return found[min(range(len(found)), key=gaps.__getitem__)]

    def depth(self, rec: Any) -> torch.Tensor:
        """``(H, W)`` float32 depth of ``rec``'s frame, metres (0 = no measurement)."""
        hit = self._depths.get(rec.frame)
        if hit is not None:
            self._depths.move_to_end(rec.frame)
            return hit
        reader = getattr(self.dataset, "frame_depth", None)
        if callable(reader):
            depth = reader(rec.frame)
        else:
            whole = dataclasses.replace(rec, box=_WHOLE_IMAGE, mask_source="")
            depth = self.dataset._read_crop(whole).depth_m
        out = torch.as_tensor(depth, dtype=torch.float32)
        if out.ndim != 2:
            raise ValueError(f"depth image of {rec.frame!r} is {tuple(out.shape)}, not (H, W)")
        self._depths[rec.frame] = out
        while len(self._depths) > self._cache:
            self._depths.popitem(last=False)
        return out


class ClassModel:
    """What VSD renders of one class: ``points (M, 3)`` and their ``normals`` (object frame),
    the splat ``radius`` and the ``diameter`` (metres)."""

    def __init__(self, points: torch.Tensor, diameter: float) -> None:
        self.points = points.detach().to(torch.float64).cpu()
        self.normals = torch.as_tensor(point_normals(self.points))
        self.radius = splat_radius(self.points)
        self.diameter = float(diameter)


def frame_inputs(
    frames: FrameSource,
    batch: Mapping[str, Any],
    estimates: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
    models: dict[int, ClassModel],
    metric: Any,
) -> dict[str, dict[str, torch.Tensor]]:
    """The camera inputs of ``PoseMetrics.update`` for each estimate set of one test batch.

    Args:
        frames: the set's :class:`FrameSource`.
        batch: the test batch (``frame``, ``obj_id``, ``R``, ``t``, optionally ``valid``).
        estimates: ``{name: (R (B, 3, 3), t (B, 3) metres)}``, e.g. ``{"test": ..., "baseline":
            ...}``.
        models: a dict the caller keeps across batches (filled here per class on first use).
        metric: a :class:`~dttd.metrics.PoseMetrics` (its model points, diameters, VSD taus).
    Returns:
        ``{name: {"K": (B, 3, 3), "image_width": (B,) pixels, "vsd": (B, T)}}`` on the batch's
        device (VSD of an invalid instance: 1, a failure; the metric counts it as one anyway).
    """
    obj_id = [int(k) for k in batch["obj_id"].reshape(-1).tolist()]
    device = batch["R"].device  # rendered where the batch is (float64: exact, rank-independent)
    R_gt = batch["R"].detach().to(torch.float64)
    t_gt = batch["t"].detach().to(torch.float64)
    t_cpu = t_gt.cpu()
    recs = [frames.record(f, k, t_cpu[i]) for i, (f, k) in enumerate(zip(batch["frame"], obj_id))]
    K = torch.tensor([r.K for r in recs], dtype=torch.float64, device=device).reshape(-1, 3, 3)
    depths = [frames.depth(r) for r in recs]
    width = torch.tensor([float(d.shape[1]) for d in depths], dtype=torch.float64, device=device)
    valid = batch.get("valid")
    valid_list = [True] * len(recs) if valid is None else valid.reshape(-1).tolist()
    errors = {name: torch.ones(len(recs), len(metric.vsd_taus), dtype=torch.float64,
                               device=device) for name in estimates}  # fmt: skip
    for k in sorted(set(obj_id)):
        idx = [i for i, c in enumerate(obj_id) if c == k and valid_list[i]]
        if not idx:
            continue
        if k not in models:
            models[k] = ClassModel(metric.model_points(k), metric.diameters[k])
        model = models[k]
        sel = torch.tensor(idx, device=device)
        est = [(R.detach().to(torch.float64)[sel], t.detach().to(torch.float64)[sel])
               for R, t in estimates.values()]  # fmt: skip
        scored = vsd(est, R_gt[sel], t_gt[sel], K[sel], [depths[i] for i in idx],
                     model.points.to(device), model.diameter, model.radius,
                     normals=model.normals.to(device), taus=metric.vsd_taus)  # fmt: skip
        for name, e in zip(estimates, scored, strict=True):
            errors[name][sel] = e
    return {name: {"K": K, "image_width": width, "vsd": errors[name]} for name in estimates}


def _loader_dataset(trainer: Any, dataloader_idx: int) -> Any:
    """The dataset of the trainer's test loader ``dataloader_idx`` (None if none)."""
    loaders = getattr(trainer, "test_dataloaders", None)
    if isinstance(loaders, Sequence):
        loaders = loaders[dataloader_idx] if dataloader_idx < len(loaders) else None
    return getattr(loaders, "dataset", None)


class BopTestRecorder:
    """The test stage's BOP bookkeeping, per evaluation set: each set's :class:`FrameSource`, the
    classes' render models, and per instance the ids its sample carried, its score, its share of
    the batch's seconds and whether it is valid (for :class:`BopExport`)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the sets' frames, render models and instances (a new test stage)."""
        self.models: dict[int, ClassModel] = {}
        self._frames: dict[str | None, FrameSource | None] = {}
        self._rows: dict[str | None, list[tuple]] = {}
        self.warnings: list[str] = []

    def metric_inputs(
        self,
        set_name: str | None,
        trainer: Any,
        dataloader_idx: int,
        batch: Mapping[str, Any],
        estimates: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
        metric: Any,
    ) -> dict[str, dict[str, torch.Tensor]]:
        """:func:`frame_inputs` for the batch of test loader ``dataloader_idx``; ``{name: {}}``
        (no MSPD, VSD) where its dataset has no instance records (a warning, once)."""
        if set_name not in self._frames:
            dataset = _loader_dataset(trainer, dataloader_idx)
            try:
                self._frames[set_name] = FrameSource(dataset)
            except TypeError as err:
                self._frames[set_name] = None
                self.warnings.append(f"test set {set_name or 'test'}: no MSPD / VSD ({err})")
        frames = self._frames[set_name]
        if frames is None:
            return {name: {} for name in estimates}
        return frame_inputs(frames, batch, estimates, self.models, metric)

    def record(
        self, set_name: str | None, batch: Mapping[str, Any], score: torch.Tensor, seconds: float
    ) -> None:
        """Keep the batch's per-instance BOP fields (``score (B,)``; ``seconds`` the batch's)."""
        B = int(batch["obj_id"].numel())
        scene, image = batch.get("scene_id"), batch.get("im_id")
        ids = (
            [None] * B
            if scene is None or image is None
            else list(zip(scene.reshape(-1).tolist(), image.reshape(-1).tolist(), strict=True))
        )
        valid = batch.get("valid")
        flags = [True] * B if valid is None else [bool(v) for v in valid.reshape(-1).tolist()]
        scores = score.detach().reshape(-1).float().cpu().tolist()
        self._rows.setdefault(set_name, []).extend(
            zip(ids, scores, [seconds / max(B, 1)] * B, flags, strict=True)
        )

    def rows(self, set_name: str | None) -> list[tuple]:
        """This rank's ``(sample ids, score, seconds, valid)`` per instance, in test order."""
        return self._rows.get(set_name, [])
