"""What a dataset knows of its objects besides their points: diameter, symmetries, family.

Read from the release's BOP-style ``models_info.json`` where it has one (DTTD-Mobile layout:
``root/objects/models_info.json``, keyed by the ids of ``objectids.csv``; YCB-Video:
``root/models/models_info.json``, keyed by the 1-based lines of ``classes.txt``). Objects it does
not describe, and datasets without the file, get shape symmetries estimated from their CAD points
(:func:`dttd.symmetry.estimate_shape_symmetries`) and appearance symmetries only where the dataset
lists the object as symmetric (YCB-Video's five ADD-S objects); estimates are cached next to the
instance index (``root/.dttd_cache/``) so each object is estimated once per release.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from dttd.data.checks import DatasetError
from dttd.symmetry import (
    ObjectInfo,
    SymmetryError,
    object_info_from_points,
    read_models_info,
    write_models_info,
)

__all__ = ["listed_symmetric", "load_object_info", "symmetric_by_appearance"]

log = logging.getLogger(__name__)
_ESTIMATE_VERSION = 1


def _points_key(points: torch.Tensor) -> str:
    return hashlib.sha256(points.numpy().astype(np.float64).tobytes()).hexdigest()[:16]


def _estimated(
    root: Path, class_names: Mapping[int, str], points: Mapping[int, torch.Tensor],
    symmetric: Sequence[int],
) -> dict[int, ObjectInfo]:  # fmt: skip
    """Estimated infos of ``points``' classes, from the cache when its points match."""
    cache = root / ".dttd_cache" / "estimated_models_info.json"
    keys = {c: f"{class_names[c]}:{_points_key(p)}:{c in symmetric}" for c, p in points.items()}
    cached: dict[int, ObjectInfo] = {}
    if cache.is_file():
        try:
            meta = json.loads(cache.with_suffix(".keys.json").read_text())
            infos = read_models_info(cache)
            if meta.get("version") == _ESTIMATE_VERSION:
                for c, key in keys.items():
                    if meta["keys"].get(str(c + 1)) == key and (c + 1) in infos:
                        cached[c] = infos[c + 1]
        except (OSError, ValueError, KeyError, SymmetryError):
            cached = {}
    todo = [c for c in points if c not in cached]
    if todo:
        log.info("estimating the shape symmetries of %d objects from their points", len(todo))
    for c in todo:
        cached[c] = object_info_from_points(points[c].numpy(), c in symmetric)
    if todo:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_models_info(cache, {c + 1: i for c, i in cached.items()},
                              {c + 1: points[c].numpy() for c in cached})  # fmt: skip
            cache.with_suffix(".keys.json").write_text(
                json.dumps(
                    {"version": _ESTIMATE_VERSION, "keys": {str(c + 1): keys[c] for c in cached}}
                )
            )
        except OSError:  # a read-only release: estimate again next time
            pass
    return cached


def load_object_info(
    root: Path,
    info_path: Path,
    class_names: Mapping[int, str],
    points: Mapping[int, torch.Tensor],
    listed_symmetric: Sequence[int] = (),
) -> dict[int, ObjectInfo]:
    """``{0-based class index: ObjectInfo}`` for every class with model points.

    Args:
        root: the dataset root (for the estimate cache).
        info_path: the release's ``models_info.json`` (may be absent); keyed by the on-disk id
            (class index + 1).
        class_names, points: the dataset's classes and their full CAD point sets (metres).
        listed_symmetric: classes the dataset lists as symmetric (their appearance symmetries are
            the shape ones where no ``models_info.json`` entry says otherwise).
    """
    described: dict[int, ObjectInfo] = {}
    if info_path.is_file():
        try:
            on_disk = read_models_info(info_path)
        except SymmetryError as err:
            raise DatasetError(str(err)) from None
        unknown = sorted(i for i in on_disk if i - 1 not in class_names)
        if unknown:
            log.warning("%s: entries for ids %s that are not classes of the dataset", info_path,
                        unknown)  # fmt: skip
        described = {i - 1: info for i, info in on_disk.items() if i - 1 in points}
    missing = {c: p for c, p in points.items() if c not in described}
    if missing:
        described.update(_estimated(root, class_names, missing, listed_symmetric))
    return dict(sorted(described.items()))


def listed_symmetric(
    info_path: Path, class_names: Mapping[int, str], listed: Sequence[int] = ()
) -> list[int]:
    """The ADD-S classes without estimating anything: those with appearance symmetries in
    ``info_path`` (when the release has the file; the ids it leaves out keep ``listed``), else
    the dataset's own list ``listed``."""
    if not info_path.is_file():
        return sorted(set(listed))
    try:
        on_disk = read_models_info(info_path)
    except SymmetryError as err:
        raise DatasetError(str(err)) from None
    described = {i - 1 for i in on_disk}
    from_file = {i - 1 for i, info in on_disk.items() if not info.appearance.trivial}
    return sorted((from_file | (set(listed) - described)) & set(class_names))


def symmetric_by_appearance(infos: Mapping[int, ObjectInfo]) -> list[int]:
    """Classes with an appearance symmetry besides the identity (ADD-S classes for ADD(S))."""
    return sorted(c for c, info in infos.items() if not info.appearance.trivial)
