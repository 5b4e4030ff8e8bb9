"""The dataset base every format subclasses: options, the instance index and its cache.

A format (:mod:`dttd.data.dttd_mobile`, :mod:`dttd.data.ycb_video`) reads its files with the
checks of :mod:`dttd.data.checks` and turns instances into samples with
:mod:`dttd.data.transforms`; :class:`InstanceDataset` indexes the split once (the index is cached
under ``root/.dttd_cache/``, keyed by the split content, the index options and the
modification times of the files it was built from, so an edited frame is re-indexed) and serves
:class:`~dttd.data.sample.Sample` dicts. :class:`DatasetOptions` holds the options every format
shares.

What is skipped instead of raising, counted in ``dataset.skipped`` (reason -> count) and logged
as a warning: instances with fewer than ``min_valid_pixels`` pixels of ``mask & depth > 0`` (an
object with no valid pixels), and (DTTD-Mobile) objects present in the label but not listed in
the meta ``objects``.
"""

from __future__ import annotations

import abc
import dataclasses
import hashlib
import json
import logging
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypedDict

import numpy as np
import torch
from tqdm.auto import tqdm

from dttd.data.checks import DatasetError
from dttd.data.sample import Sample
from dttd.data.transforms import CropData, build_sample, placeholder_sample, subset_model_points
from dttd.utils.io import atomic_write_text

__all__ = [
    "DatasetOptions",
    "InstanceDataset",
    "InstanceRecord",
    "resolve_symmetric",
]

log = logging.getLogger(__name__)

CACHE_CROPS = ("none", "lazy", "preload")


@dataclass(frozen=True)
class DatasetOptions:
    """The options every dataset format takes (``conf/data/default.yaml`` holds their
    defaults for the configs; these are the Python defaults).

    num_points: N sampled points per instance.
    crop_size: S, side of the resized crop (pixels).
    num_model_points: M model points in ``model_points``/``target`` (a fixed seeded subset per
        class); ``eval_model_points`` keeps the full sets.
    augment: colour jitter + shared random translation (training only).
    min_valid_pixels: instances with fewer ``mask & depth > 0`` pixels are skipped at index time
        (counted in ``skipped["too_few_valid_pixels"]``).
    seed: seeds the model point subsets and the evaluation sampling.
    symmetric_classes: override of the ADD-S classes (0-based indices or names); ``None`` = the
        dataset's.
    cache_crops: ``"none"``, ``"lazy"`` (an in-RAM crop cache filled on first use; ``True``)
        or ``"preload"`` (every crop decoded now, shared with forked workers).
    index_cache: keep the instance index in ``root/.dttd_cache/`` (skipped silently when the
        root is read-only).
    index_workers: threads decoding labels and depth while indexing.
    progress: progress bars for large indexes and preloads.
    translation_noise: half-width (metres) of the training translation augmentation.
    color_jitter: brightness, contrast, saturation, hue of the training colour jitter.
    """

    num_points: int = 1000
    crop_size: int = 160
    num_model_points: int = 500
    augment: bool = False
    min_valid_pixels: int = 50
    seed: int = 0
    symmetric_classes: tuple[int | str, ...] | None = None
    cache_crops: str | bool = "none"  # a bool is normalised: True = "lazy"
    index_cache: bool = True
    index_workers: int = 2
    progress: bool = True
    translation_noise: float = 0.02
    color_jitter: tuple[float, ...] = (0.2, 0.2, 0.2, 0.05)

    def __post_init__(self) -> None:
        if self.num_points < 1 or self.crop_size < 1 or self.num_model_points < 1:
            raise ValueError(
                "num_points, crop_size and num_model_points must be >= 1, got "
                f"{self.num_points}, {self.crop_size}, {self.num_model_points}"
            )
        mode = self.cache_crops
        if isinstance(mode, bool):
            mode = "lazy" if mode else "none"
        if mode not in CACHE_CROPS:
            raise ValueError(
                f"cache_crops must be none|lazy|preload (or a bool), got {self.cache_crops!r}"
            )
        set_ = object.__setattr__  # frozen: normalise once, here
        set_(self, "cache_crops", mode)
        set_(self, "index_workers", max(1, int(self.index_workers)))
        set_(self, "color_jitter", tuple(float(x) for x in self.color_jitter))
        if self.symmetric_classes is not None:
            set_(self, "symmetric_classes", tuple(self.symmetric_classes))

    @classmethod
    def of(cls, options: DatasetOptions | None = None, **overrides) -> DatasetOptions:
        """``options`` (default: the defaults) with ``overrides`` replaced; an unknown name
        raises a ``TypeError`` that lists the known ones."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise TypeError(f"unknown dataset option(s) {unknown}; known: {sorted(known)}")
        return dataclasses.replace(options or cls(), **overrides)


@dataclass
class InstanceRecord:
    """One object instance of the index: everything ``__getitem__`` needs besides pixels.

    ``box`` is the crop box ``(rmin, rmax, cmin, cmax)`` (max exclusive) in the full image,
    ``R (3,3)``, ``t (3,)`` metres and ``K (3,3)`` are nested lists (JSON-serialisable, for the
    on-disk index cache), ``obj_id`` is 0-based, ``valid=False`` marks a lost detection.
    ``mask_source`` names the file the mask comes from when it is not the ground-truth label.
    """

    frame: str
    obj_id: int
    R: list
    t: list
    K: list
    box: tuple[int, int, int, int]
    n_valid: int
    depth_add: float = float("nan")
    valid: bool = True
    mask_source: str = ""
    extra: dict | None = None


class _SampleFields(TypedDict):
    """The keyword arguments :func:`build_sample` and :func:`placeholder_sample` share."""

    R: np.ndarray
    t: np.ndarray
    obj_id: int
    model_points: np.ndarray
    frame: str
    num_points: int
    crop_size: int


class InstanceDataset(torch.utils.data.Dataset, abc.ABC):
    """Map-style dataset over object instances; the formats subclass it.

    Subclasses set ``root``, ``frames``, ``class_names``, ``num_classes``,
    ``symmetric_classes``, ``eval_model_points`` and ``object_info_source`` (what
    :attr:`object_info` reads: diameters, symmetries, families) before calling :meth:`_build`,
    and
    implement :meth:`_index_frame` (read a frame's labels, return its instances and skip
    reasons) and :meth:`_read_crop` (decode one instance's crop).
    """

    INDEX_VERSION = 1

    root: Path
    frames: list[str]
    class_names: dict[int, str]
    num_classes: int
    symmetric_classes: list[int]
    eval_model_points: dict[int, torch.Tensor]
    #: ``(models_info.json path, classes the release lists as symmetric)``: where
    #: :attr:`object_info` comes from (read, or estimated, on first use: indexing never waits
    #: for it).
    object_info_source: tuple[Path, list[int]]

    # The options as attributes (``self.num_points``, ...), set from DatasetOptions' fields.
    num_points: int
    crop_size: int
    num_model_points: int
    augment: bool
    min_valid_pixels: int
    seed: int
    cache_crops: str
    index_cache: bool
    index_workers: int
    progress: bool
    translation_noise: float
    color_jitter: tuple[float, ...]

    def _set_options(self, options: DatasetOptions) -> None:
        """Every option becomes an attribute, except ``symmetric_classes``: that attribute is
        the resolved class list, which each format derives from the override."""
        self.options = options
        for f in dataclasses.fields(options):
            if f.name != "symmetric_classes":
                setattr(self, f.name, getattr(options, f.name))
        self._crop_cache: dict[int, CropData] = {}

    # -- to implement -----------------------------------------------------------------------

    @abc.abstractmethod
    def _index_frame(self, position: int, frame: str) -> tuple[list[InstanceRecord], dict]:
        """Instances of ``frame`` (line ``position`` of the split) and ``{reason: count}``."""

    @abc.abstractmethod
    def _read_crop(self, rec: InstanceRecord) -> CropData:
        """Decode the crop of one instance (colour, depth in metres, mask)."""

    def _index_key_parts(self) -> dict:
        """Everything besides the split content that changes the index (for the cache key)."""
        return {"min_valid_pixels": self.min_valid_pixels}

    def _frame_files(self, frame: str) -> Sequence[Path]:
        """The files the index reads for ``frame`` (their times key the index cache)."""
        return ()

    def _frame_location(self, frame: str) -> Path:
        """Where ``frame``'s files live, for error messages."""
        return self.root / frame

    def _files_signature(self) -> str:
        """A hash of (mtime, size) of every file the index reads: an edited frame invalidates
        the cached index (one ``stat`` per file, far cheaper than re-indexing)."""
        h = hashlib.sha1()
        for frame in self.frames:
            for path in self._frame_files(frame):
                try:
                    st = os.stat(path)
                    h.update(f"{path.name}:{st.st_mtime_ns}:{st.st_size};".encode())
                except (OSError, ValueError):
                    h.update(f"{path.name}:missing;".encode())
        return h.hexdigest()

    # -- index --------------------------------------------------------------------------------

    def _build(self, split_path: Path, extra_key_files: Sequence[Path] = ()) -> None:
        """Build (or load from the cache) the instance index, the model point subsets, and
        preload the crop cache when asked."""
        self.split_file = split_path
        key_src = {
            "version": self.INDEX_VERSION,
            "class": type(self).__name__,
            "root": str(self.root.resolve()),
            "split": str(split_path.resolve()),
            "frames": self.frames,
            "files": [(str(p), p.stat().st_mtime_ns) for p in (split_path, *extra_key_files)],
            **self._index_key_parts(),
        }
        if self.index_cache:
            key_src["frame_files"] = self._files_signature()
        key = hashlib.sha1(json.dumps(key_src, sort_keys=True).encode()).hexdigest()[:16]
        cache_path = self.root / ".dttd_cache" / f"index-{split_path.stem}-{key}.json"
        loaded = self._load_index(cache_path) if self.index_cache else None
        if loaded is None:
            records, skipped = self._scan_frames()
            if self.index_cache:
                self._save_index(cache_path, records, skipped)
        else:
            records, skipped = loaded
        if not records:
            raise DatasetError(
                f"{split_path}: no usable object instance in its {len(self.frames)} frames "
                f"(skipped: {skipped or 'none'}; min_valid_pixels = {self.min_valid_pixels})"
            )
        self.records: list[InstanceRecord] = records
        self.skipped: dict[str, int] = skipped
        self.lost_detections = sum(not r.valid for r in records)
        missing = sorted({r.obj_id for r in records} - set(self.eval_model_points))
        if missing:
            names = [self.class_names.get(c, str(c)) for c in missing]
            listed = getattr(self, "objects_file", None)
            raise DatasetError(
                f"{self.root}: no model points (points.xyz) for classes {names}"
                + (f" listed in {listed}" if listed else "")
            )
        self.model_points = {
            c: subset_model_points(p.numpy(), self.num_model_points, self.seed * 1000 + c)
            for c, p in self.eval_model_points.items()
        }
        log.log(
            logging.WARNING if skipped else logging.INFO,
            "%s %s: %d instances from %d frames; skipped %s; lost detections %d",
            type(self).__name__,
            split_path,
            len(records),
            len(self.frames),
            skipped or "none",
            self.lost_detections,
        )
        if self.cache_crops == "preload":
            self.preload()

    def _scan_frames(self) -> tuple[list[InstanceRecord], dict[str, int]]:
        jobs = list(enumerate(self.frames))
        show = self.progress and len(jobs) >= 200
        # cv2 decoding and numpy release the GIL, so threads overlap the per-frame work.
        with ThreadPoolExecutor(self.index_workers) as pool:
            results = pool.map(lambda job: self._index_frame_checked(*job), jobs)
            results = tqdm(
                results, total=len(jobs), disable=not show, desc=f"index {type(self).__name__}"
            )
            records: list[InstanceRecord] = []
            skipped: dict[str, int] = {}
            for recs, skips in results:
                records += recs
                for reason, n in skips.items():
                    skipped[reason] = skipped.get(reason, 0) + n
        return records, skipped

    def _index_frame_checked(self, position: int, frame: str):
        """:meth:`_index_frame`; an unexpected exception becomes a :class:`DatasetError` that
        names the split line and the frame's files (the formats raise named errors themselves
        for every fault they know of; this is the safety net)."""
        try:
            return self._index_frame(position, frame)
        except DatasetError:
            raise
        except Exception as e:
            raise DatasetError(
                f"{self.split_file}: line {position + 1}, frame {frame!r} "
                f"({self._frame_location(frame)}*): {type(e).__name__}: {e}"
            ) from e

    @staticmethod
    def _load_index(path: Path) -> tuple[list[InstanceRecord], dict[str, int]] | None:
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
            records = [InstanceRecord(**{**r, "box": tuple(r["box"])}) for r in data["records"]]
            return records, dict(data["skipped"])
        except (ValueError, KeyError, TypeError) as e:
            log.warning("ignoring unreadable index cache %s (%s)", path, e)
            return None

    @staticmethod
    def _save_index(path: Path, records: list[InstanceRecord], skipped: dict[str, int]) -> None:
        try:
            atomic_write_text(
                path, json.dumps({"records": [asdict(r) for r in records], "skipped": skipped})
            )
        except OSError as e:  # a read-only dataset: keep the index in memory only
            log.info("index cache not written (%s)", e)

    # -- crops --------------------------------------------------------------------------------

    def crop(self, index: int) -> CropData:
        """The decoded crop of instance ``index`` (from the cache when enabled)."""
        hit = self._crop_cache.get(index)
        if hit is not None:
            return hit
        crop = self._read_crop(self.records[index])
        if self.cache_crops != "none":
            self._crop_cache[index] = crop
        return crop

    def preload(self) -> None:
        """Decode every instance's crop into the in-RAM cache (a progress bar for many).

        Done in the main process before DataLoader workers fork, the cache is shared copy-on-
        write; a lazily filled cache is per worker instead.
        """
        if self.cache_crops == "none":
            self.cache_crops = "lazy"
        todo = [i for i, r in enumerate(self.records) if r.valid and i not in self._crop_cache]
        with ThreadPoolExecutor(self.index_workers) as pool:
            crops = pool.map(lambda i: self._read_crop(self.records[i]), todo)
            show = self.progress and len(todo) >= 200
            for i, c in zip(
                todo, tqdm(crops, total=len(todo), disable=not show, desc="cache crops")
            ):
                self._crop_cache[i] = c

    @property
    def cache_nbytes(self) -> int:
        """Bytes held by the crop cache."""
        return sum(c.nbytes for c in self._crop_cache.values())

    # -- samples ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.records)

    def _rng(self, index: int) -> np.random.Generator:
        if self.augment:
            # Drawn from torch's RNG so torch.manual_seed and per-worker seeding apply.
            return np.random.default_rng(int(torch.randint(0, 2**62, ()).item()))
        return np.random.default_rng([self.seed, index])  # evaluation: reproducible samples

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < len(self.records):
            raise IndexError(f"index {index} out of range for {len(self.records)} instances")
        rec = self.records[index]
        common: _SampleFields = {
            "R": np.asarray(rec.R),
            "t": np.asarray(rec.t),
            "obj_id": rec.obj_id,
            "model_points": self.model_points[rec.obj_id],
            "frame": rec.frame,
            "num_points": self.num_points,
            "crop_size": self.crop_size,
        }
        if not rec.valid:
            return placeholder_sample(**common)
        return build_sample(
            self.crop(index),
            K=np.asarray(rec.K),
            rng=self._rng(index),
            augment=self.augment,
            translation_noise=self.translation_noise,
            jitter=self.color_jitter,
            depth_add_m=rec.depth_add,
            **common,
        )

    @property
    def object_info(self) -> dict:
        """``{class index: ObjectInfo}`` (:mod:`dttd.data.object_info`), loaded on first use."""
        cached = self.__dict__.get("_object_info")
        if cached is None:
            from dttd.data.object_info import load_object_info

            path, listed = self.object_info_source
            cached = load_object_info(
                self.root, path, self.class_names, self.eval_model_points, listed
            )
            self.__dict__["_object_info"] = cached
        return cached

    def instance_frames(self) -> list[str]:
        """Frame id of every instance, in index order."""
        return [r.frame for r in self.records]


def resolve_symmetric(
    override: Sequence[int | str] | None, default_names: Sequence[str], class_names: dict[int, str]
) -> list[int]:
    """0-based symmetric class indices: ``override`` (indices or names) or the defaults present."""
    by_name = {n: i for i, n in class_names.items()}
    if override is None:
        return sorted(by_name[n] for n in default_names if n in by_name)
    out = []
    for c in override:
        if isinstance(c, str) and not c.lstrip("-").isdigit():
            if c not in by_name:
                raise ValueError(f"symmetric class {c!r} is not a class name ({sorted(by_name)})")
            out.append(by_name[c])
        else:
            if int(c) not in class_names:
                raise ValueError(f"symmetric class index {c} is not a class (0-based)")
            out.append(int(c))
    return sorted(set(out))
