"""``DTTDDataModule``: one LightningDataModule for the synthetic, DTTD-Mobile, YCB-Video and BOP
data.

``source="synthetic"`` generates a DTTD-Mobile-layout dataset on first use into
``<data_dir>/synthetic-<config_hash>/`` (the hash of the generator config, so a changed config
never reuses stale data; a complete dataset holds ``generator_config.json`` and is reused), then
reads it with :class:`~dttd.data.dttd_mobile.DTTDMobileDataset`. The real sources read a
release tree at ``root``; where a release has no validation list the validation set is a
fixed-seed subset of the test frames (``val_size`` frames).

A real source's root is checked in the constructor (it must exist and hold the release's
``data/`` directory: DTTD-Mobile also ``config/``, YCB-Video ``data/`` or ``data_syn/``, BOP
``models/``), and ``setup`` checks that every split file (BOP: split directory) the stage needs
exists before it indexes any of them, so a wrong path fails at once with a message naming it.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.distributed as dist
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset

from dttd.data.checks import DatasetError
from dttd.data.instances import DatasetOptions, InstanceDataset
from dttd.data.sources import SOURCES, get_source, synthetic_dataset_dir

__all__ = [
    "DTTDDataModule",
    "frame_subset",
    "synthetic_complete",
]

log = logging.getLogger(__name__)


def synthetic_complete(root: Path) -> bool:
    """True when ``root`` holds a completely generated synthetic dataset (the generator writes
    ``generator_config.json`` with ``complete: false`` first and ``true`` at the end)."""
    path = root / "generator_config.json"
    try:
        return bool(json.loads(path.read_text()).get("complete", False))
    except (OSError, ValueError):
        return False


def frame_subset(dataset: InstanceDataset, num_frames: int, seed: int) -> Subset:
    """The instances of ``num_frames`` frames of ``dataset`` drawn with a fixed seed (all
    frames when it has fewer), in index order."""
    frames = sorted(set(dataset.instance_frames()))
    if num_frames < len(frames):
        pick = np.random.default_rng(seed).choice(len(frames), size=num_frames, replace=False)
        keep = {frames[i] for i in pick}
    else:
        keep = set(frames)
    return Subset(dataset, [i for i, f in enumerate(dataset.instance_frames()) if f in keep])


class DTTDDataModule(L.LightningDataModule):
    """Train / val / test DataLoaders of object-instance samples.

    Args:
        source: a row of :data:`dttd.data.sources.SOURCES` (``"synthetic"``, ``"dttd_mobile"``,
            ``"ycb_video"``, ``"bop"``).
        root: dataset root for the real sources (required there); for ``synthetic`` an existing
            generated tree to use as is (default: generated under ``data_dir``).
        data_dir: where ``synthetic-<hash>/`` datasets are generated and cached.
        synthetic: :class:`~dttd.data.synthetic.SyntheticConfig` fields (``synthetic`` only).
        generator_workers: processes for the generator.
        train_split, val_split, test_split: split files (BOP: directories), absolute or under
            the root; ``None`` = the source's default (:data:`dttd.data.sources.SOURCES`). A
            ``val_split`` of ``None`` where the source has none = ``val_size`` test frames.
        val_size: number of test frames in that validation subset.
        val_frames: validate on this many frames of the validation split (a fixed-seed subset,
            ``val_seed``; every set alike); ``None``: all of them.
        val_seed: seed of that subset.
        batch_size: training batch size; ``eval_batch_size`` (default: the same) for val/test.
        num_workers, pin_memory, persistent_workers: DataLoader options
            (``persistent_workers`` only applies with ``num_workers > 0``).
        num_points, crop_size, num_model_points, min_valid_pixels, seed: dataset options.
        augment: training augmentation (never applied to val/test).
        cache_crops: ``"none" | "lazy" | "preload"`` in-RAM crop cache of every dataset.
        index_cache: keep the instance index in ``<root>/.dttd_cache/``.
        mask_source: YCB-Video test masks, ``"gt"`` or ``"posecnn"`` (validation always uses
            ground-truth masks).
        targets_file: BOP: the test split's targets (``"auto"``: ``test_targets_bop19.json`` where
            the root has it; ``"none"``: every instance; a path); ``None`` for the other sources.
        symmetric_classes: override of the dataset's symmetric classes (indices or names).
        drop_last: drop the last incomplete training batch.
        progress: progress bars for generation, indexing, preloading.
        extra_sets: more synthetic datasets beside this one, ``{name: {"synthetic": generator
            fields, "train": bool}}``, each this dataset's generator config with the set's
            fields merged over it (so a preset's sizes apply to every set); each is generated
            on first use, validated and tested beside the main split (logged as
            ``val_<name>/*``, ``test_<name>/*``), and with ``train: true`` its training split
            joins the training set. ``source=synthetic`` only; the objects must be the main
            dataset's.
        split_label: what the main split is called in tables (e.g. ``dttd_level``).
    """

    def __init__(
        self,
        source: str = "synthetic",
        *,
        root: str | os.PathLike | None = None,
        data_dir: str | os.PathLike = "data",
        synthetic: Mapping | None = None,
        generator_workers: int = 2,
        train_split: str | None = None,
        val_split: str | None = None,
        test_split: str | None = None,
        val_size: int = 100,
        val_frames: int | None = None,
        val_seed: int = 0,
        batch_size: int = 16,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        pin_memory: bool = False,
        persistent_workers: bool = False,
        num_points: int = 1000,
        crop_size: int = 160,
        num_model_points: int = 500,
        min_valid_pixels: int = 50,
        augment: bool = True,
        cache_crops: bool | str = "none",
        index_cache: bool = True,
        mask_source: str = "gt",
        targets_file: str | None = None,
        symmetric_classes: Sequence[int | str] | None = None,
        seed: int = 0,
        drop_last: bool = False,
        progress: bool = True,
        extra_sets: Mapping[str, Mapping[str, Any]] | None = None,
        split_label: str | None = None,
    ) -> None:
        super().__init__()
        spec = get_source(source)
        self.source, self.spec = source, spec
        self.synthetic_config = dict(_to_container(synthetic) or {})
        if not spec.generated and self.synthetic_config:
            raise ValueError(f"data.synthetic is only used with source='synthetic', not {source!r}")
        if spec.generated:  # every generator field checked now, before any data is generated
            from dttd.data.synthetic import SyntheticConfig

            try:
                SyntheticConfig.from_dict(self.synthetic_config)
            except (TypeError, ValueError) as err:
                raise ValueError(f"data.synthetic: {err}") from err
        if mask_source not in ("gt", "posecnn"):
            raise ValueError(f"data.mask_source must be 'gt' or 'posecnn', got {mask_source!r}")
        if mask_source == "posecnn" and "mask_source" not in spec.options:
            takes = [name for name, other in SOURCES.items() if "mask_source" in other.options]
            raise ValueError(f"data.mask_source='posecnn' needs source={' or '.join(takes)}")
        if targets_file is not None and "targets_file" not in spec.options:
            raise ValueError(f"data.targets_file is only read by source=bop, not {source!r}")
        self.targets_file = targets_file
        self.data_dir = Path(data_dir)
        self.root = Path(root) if root not in (None, "") else None
        if spec.root_env_var and (self.root is None or not self.root.is_dir()):
            raise DatasetError(
                f"{source} root {self.root if self.root else '(not set)'} is not a directory: "
                f"set data.root=/path/to/{source} on the command line or the environment "
                f"variable {spec.root_env_var}"
            )
        for options in spec.required_layout:
            assert self.root is not None
            if not any((self.root / d).is_dir() for d in options):
                raise DatasetError(
                    f"{self.root}: not a {source} tree: it has no "
                    f"{' or '.join(d + '/' for d in options)} directory (data.root should "
                    f"point at the release's top folder; see docs/REFERENCE.md section 2)"
                )
        given = {"train": train_split, "val": val_split, "test": test_split}
        self.splits = {name: split or spec.splits[name] for name, split in given.items()}
        self.generator_workers = int(generator_workers)
        self.val_size = int(val_size)
        if val_frames is not None and (isinstance(val_frames, bool) or int(val_frames) < 1):
            raise ValueError(f"data.val_frames must be a frame count >= 1 or null, got "
                             f"{val_frames!r}")  # fmt: skip
        self.val_frames = None if val_frames is None else int(val_frames)
        self.val_seed = int(val_seed)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.num_workers = int(num_workers)
        self.pin_memory = bool(pin_memory)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.mask_source = mask_source
        self.drop_last = bool(drop_last)
        self.progress = bool(progress)
        self.augment = bool(augment)
        self.dataset_options = DatasetOptions(
            num_points=int(num_points), crop_size=int(crop_size),
            num_model_points=int(num_model_points), min_valid_pixels=int(min_valid_pixels),
            seed=int(seed), cache_crops=cache_crops, index_cache=bool(index_cache),
            progress=bool(progress),
            symmetric_classes=None if symmetric_classes is None else tuple(symmetric_classes),
        )  # fmt: skip
        self.split_label = str(split_label) if split_label else "test"
        self.extra_sets = self._build_extra_sets(
            _to_container(extra_sets) or {},
            dict(
                data_dir=data_dir, generator_workers=generator_workers, val_size=val_size,
                val_frames=val_frames, val_seed=val_seed, batch_size=batch_size, eval_batch_size=eval_batch_size,
                num_workers=num_workers, pin_memory=pin_memory,
                persistent_workers=persistent_workers, num_points=num_points,
                crop_size=crop_size, num_model_points=num_model_points,
                min_valid_pixels=min_valid_pixels, augment=augment, cache_crops=cache_crops,
                index_cache=index_cache, symmetric_classes=symmetric_classes, seed=seed,
                drop_last=drop_last, progress=progress,
            ),
        )  # fmt: skip
        self.train_dataset: Dataset | None = None  # an InstanceDataset, or a ConcatDataset of them
        self.val_dataset: Dataset | None = None  # an InstanceDataset or a Subset of one
        self.test_dataset: InstanceDataset | None = None
        self._reference: InstanceDataset | None = None

    def _build_extra_sets(
        self, sets: Mapping[str, Any], options: dict[str, Any]
    ) -> dict[str, tuple[DTTDDataModule, bool]]:
        """``{name: (its DataModule, joins training)}`` from the ``extra_sets`` config."""
        if sets and not self.spec.generated:
            raise ValueError(f"data.extra_sets needs source=synthetic, not {self.source!r}")
        built: dict[str, tuple[DTTDDataModule, bool]] = {}
        for name, spec in sets.items():
            where = f"data.extra_sets.{name}"
            if not str(name).isidentifier():
                raise ValueError(f"{where}: a set's name must be a plain identifier, got {name!r}")
            if not isinstance(spec, Mapping) or "synthetic" not in spec:
                raise ValueError(f"{where}: needs a 'synthetic' generator config, got {spec!r}")
            unknown = sorted(set(spec) - {"synthetic", "train"})
            if unknown:
                raise ValueError(f"{where}: unknown keys {unknown}; valid keys: synthetic, train")
            train = spec.get("train", False)
            if not isinstance(train, bool):
                raise ValueError(f"{where}.train must be true or false, got {train!r}")
            try:
                synthetic = _merged(self.synthetic_config, _to_container(spec["synthetic"]) or {})
                dm = DTTDDataModule("synthetic", synthetic=synthetic, **options)
            except (TypeError, ValueError) as err:
                raise ValueError(f"{where}: {err}") from err
            built[str(name)] = (dm, train)
        return built

    @property
    def eval_set_names(self) -> list[str | None]:
        """The evaluation sets in dataloader order: ``None`` (the main split), then the extra
        sets' names."""
        return [None, *self.extra_sets]

    def eval_set_label(self, name: str | None) -> str:
        """A set's name in tables: ``split_label`` for the main split."""
        return self.split_label if name is None else name

    # -- synthetic generation -------------------------------------------------------------------

    def synthetic_root(self) -> Path:
        """``<data_dir>/synthetic-<config_hash>`` (or ``root`` when given)."""
        if self.root is not None:
            return self.root
        return synthetic_dataset_dir(self.data_dir, self.synthetic_config)

    def prepare_data(self) -> None:
        """Generate the synthetic dataset (and the extra sets) when not complete yet (rank 0)."""
        self._prepare_extra_sets()
        if not self.spec.generated:
            return
        root = self.synthetic_root()
        if synthetic_complete(root):
            log.info("reusing synthetic dataset %s", root)
            return
        if self.root is not None:
            raise DatasetError(
                f"{root}: data.root is set for source=synthetic but holds no complete generated "
                "dataset (generator_config.json missing or generation unfinished); unset "
                "data.root to generate one under data_dir"
            )
        from dttd.data.synthetic import SyntheticConfig, generate_dataset

        cfg = SyntheticConfig.from_dict(self.synthetic_config)
        log.info("generating synthetic dataset into %s", root)
        generate_dataset(root, cfg, workers=self.generator_workers, progress=self.progress)

    def _prepare_extra_sets(self) -> None:
        for name, (dm, _) in self.extra_sets.items():
            log.info("extra set %s", name)
            dm.prepare_data()

    # -- datasets -----------------------------------------------------------------------------

    def _dataset_root(self) -> Path:
        if self.spec.generated:
            root = self.synthetic_root()
            if not synthetic_complete(root):
                raise DatasetError(f"{root}: synthetic dataset missing; call prepare_data() first")
            return root
        assert self.root is not None  # checked in __init__
        return self.root

    def _split_file(self, name: str) -> str:
        """The ``train`` or ``test`` split (every source has both; only ``val`` may be None)."""
        split = self.splits[name]
        assert split is not None, f"source {self.source!r} has no {name} split"
        return split

    def _make(self, split: str, *, augment: bool, mask_source: str = "gt",
              test: bool = False) -> InstanceDataset:  # fmt: skip
        """The dataset of ``split``; ``test``: the test split (the one BOP targets describe)."""
        given = {"mask_source": mask_source, "targets_file": self.targets_file if test else None}
        extra = {name: value for name, value in given.items() if name in self.spec.options}
        options = DatasetOptions.of(self.dataset_options, augment=augment)
        return self.spec.dataset_class()(self._dataset_root(), split, options=options, **extra)

    def setup(self, stage: str | None = None) -> None:
        """Build the datasets ``stage`` needs (``fit``, ``validate``, ``test``, ``predict`` or
        ``None`` for all); each is built once."""
        want_train = stage in (None, "fit")
        want_val = stage in (None, "fit", "validate")
        want_test = stage in (None, "test", "predict")
        self._check_splits(want_train, want_val, want_test)
        if want_train and self.train_dataset is None:
            self.train_dataset = self._make(self._split_file("train"), augment=self.augment)
            self._reference = self._reference or self.train_dataset
        if want_val and self.val_dataset is None:
            val_split = self.splits["val"]
            if val_split is not None:
                full_val = self._make(val_split, augment=False)
                self._reference = self._reference or full_val
                self.val_dataset = (
                    full_val
                    if self.val_frames is None
                    else frame_subset(full_val, self.val_frames, self.val_seed)
                )
            else:
                if self.test_dataset is not None and self.mask_source == "gt":
                    full = self.test_dataset  # reused
                else:
                    full = self._make(self._split_file("test"), augment=False, test=True)
                self.val_dataset = frame_subset(full, self.val_size, self.val_seed)
                self._reference = self._reference or full
        if want_test and self.test_dataset is None:
            self.test_dataset = self._make(
                self._split_file("test"), augment=False, mask_source=self.mask_source, test=True
            )
        self._reference = self._reference or self.test_dataset or _base(self.val_dataset)
        self._setup_extra_sets(stage, want_train)

    def _setup_extra_sets(self, stage: str | None, want_train: bool) -> None:
        """Set up the extra sets; their classes must be this dataset's; the training ones join
        the training set."""
        if not self.extra_sets:
            return
        mine = self.class_names
        joined: list[Dataset] = []
        for name, (dm, train) in self.extra_sets.items():
            dm.setup(stage if (train or stage not in (None, "fit")) else "validate")
            if dm.class_names != mine:
                raise DatasetError(
                    f"data.extra_sets.{name} ({dm.synthetic_root()}): its objects "
                    f"{dm.class_names} are not the main dataset's {mine}"
                )
            if train and want_train and dm.train_dataset is not None:
                joined.append(dm.train_dataset)
        if (
            joined
            and self.train_dataset is not None
            and not isinstance(self.train_dataset, ConcatDataset)
        ):
            self.train_dataset = ConcatDataset([self.train_dataset, *joined])

    def _check_splits(self, train: bool, val: bool, test: bool) -> None:
        """Every split file the stage needs must exist before any dataset is indexed."""
        root = self._dataset_root()
        needed: list[tuple[str, str]] = []
        if train and self.train_dataset is None:
            needed.append(("train", self._split_file("train")))
        if val and self.val_dataset is None:
            val_split = self.splits["val"]
            needed.append(
                ("val", val_split) if val_split is not None else ("test", self._split_file("test"))
            )
        if test and self.test_dataset is None:
            needed.append(("test", self._split_file("test")))
        directories = self.spec.split_kind == "directory"
        for name, split in needed:
            path = Path(split) if Path(split).is_absolute() else root / split
            if not (path.is_dir() if directories else path.is_file()):
                raise DatasetError(f"{path}: {name} split {'directory' if directories else 'list'} "
                                   f"is missing (data.{name}_split = {split!r})")  # fmt: skip

    # -- class information (after setup) --------------------------------------------------------

    def _ref(self) -> InstanceDataset:
        if self._reference is None:
            raise RuntimeError("DTTDDataModule: call setup() before reading class information")
        return self._reference

    @property
    def class_names(self) -> dict[int, str]:
        return self._ref().class_names

    @property
    def num_classes(self) -> int:
        return self._ref().num_classes

    @property
    def symmetric_classes(self) -> list[int]:
        return self._ref().symmetric_classes

    @property
    def eval_model_points(self) -> dict[int, torch.Tensor]:
        return self._ref().eval_model_points

    @property
    def object_info(self) -> dict:
        """``{class index: ObjectInfo}``: diameters, appearance and shape symmetries, families."""
        return self._ref().object_info

    # -- loaders ------------------------------------------------------------------------------

    def _loader(self, dataset: Dataset | None, *, train: bool) -> DataLoader:
        """Under DDP, evaluation splits without padding: Lightning's DistributedSampler would
        pad the last ranks with duplicates of the first samples, which changes pooled metrics;
        the unrepeated sampler evaluates every instance exactly once (ranks may get one batch
        fewer; the module never synchronises per step in evaluation)."""
        if dataset is None:
            raise RuntimeError("DTTDDataModule: dataset not built; call setup() with its stage")
        sampler = None
        if not train and dist.is_available() and dist.is_initialized():
            if dist.get_world_size() > 1:
                sampler = UnrepeatedDistributedSampler(
                    dataset, num_replicas=dist.get_world_size(), rank=dist.get_rank(),
                    shuffle=False,
                )  # fmt: skip
        return DataLoader(
            dataset,
            batch_size=self.batch_size if train else self.eval_batch_size,
            shuffle=train,
            sampler=sampler,
            drop_last=self.drop_last and train,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_dataset, train=True)

    def _eval_loaders(self, attribute: str) -> DataLoader | list[DataLoader]:
        """The main split's loader of ``attribute`` (``val_dataset`` / ``test_dataset``), then each
        extra set's: a list when there are extra sets (one dataloader index each)."""
        main = self._loader(getattr(self, attribute), train=False)
        if not self.extra_sets:
            return main
        extras = [
            dm._loader(getattr(dm, attribute), train=False) for dm, _ in self.extra_sets.values()
        ]
        return [main, *extras]

    def val_dataloader(self) -> DataLoader | list[DataLoader]:
        return self._eval_loaders("val_dataset")

    def test_dataloader(self) -> DataLoader | list[DataLoader]:
        return self._eval_loaders("test_dataset")


def _merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged into it, nested mappings key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def _base(dataset: Dataset | None) -> InstanceDataset | None:
    while isinstance(dataset, Subset):
        dataset = dataset.dataset
    assert dataset is None or isinstance(dataset, InstanceDataset)  # what setup() builds
    return dataset


def _to_container(cfg):
    """A plain dict from a Hydra ``DictConfig`` (or ``cfg`` itself)."""
    try:
        from omegaconf import DictConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        return cfg
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
