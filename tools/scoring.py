"""What the tools that score a checkpoint share: the checkpoint's module, its run's data module
and split, and the metric object's options from that data (imported by the tools beside it)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import torch
from omegaconf import DictConfig, OmegaConf

from dttd.checkpoint import load_module, load_run_config

if TYPE_CHECKING:
    from dttd.lit.module import DTTDLitModule

#: A figure the tools print: ``(PoseMetrics key, column header, decimals)``.
Figure = tuple[str, str, int]


def load_for_scoring(
    ckpt: Path, split: str, **data_options: Any
) -> tuple[DTTDLitModule, Any, Any, DictConfig]:
    """``(module in eval mode, data module set up for split, the split's loader, run config)``;
    ``split`` is ``"val"`` or ``"test"``, ``data_options`` override the run's data config (e.g.
    ``augment=False``). Exits with a message when the checkpoint has no run config beside it."""
    from hydra.utils import instantiate

    cfg = load_run_config(ckpt)
    resolved = ckpt.resolve().parent.parent / "config_resolved.yaml"
    if cfg is None and resolved.is_file():  # a probe's run (its own paths.output_dir)
        cfg = cast(DictConfig, OmegaConf.load(resolved))
    if cfg is None:
        raise SystemExit(f"{ckpt}: no run config beside the checkpoint")
    options = dict(num_workers=0, cache_crops="none", progress=False) | data_options
    dm = instantiate(cfg.data, **options)
    dm.prepare_data()
    dm.setup("test" if split == "test" else "fit")
    loader = dm.test_dataloader() if split == "test" else dm.val_dataloader()
    return load_module(ckpt).eval(), dm, loader, cfg


def metric_options(dm: Any) -> dict[str, Any]:
    """The keyword arguments of :class:`~dttd.metrics.PoseMetrics` for ``dm``'s data."""
    points = {int(k): torch.as_tensor(v) for k, v in dm.eval_model_points.items()}
    return dict(model_points=points, class_names=dm.class_names, object_info=dm.object_info,
                symmetric_classes=[int(c) for c in dm.symmetric_classes])  # fmt: skip


def print_side_by_side(
    results: Mapping[str, dict[str, Any]], figures: Sequence[Figure], title: str
) -> None:
    """One Markdown row per pooled / per-family block, each cell ``a / b / ...`` over the
    ``results`` (name -> ``PoseMetrics.compute()``) in their order; ``figures`` are
    ``(key, header, decimals)``."""
    names = list(results)
    print(f"\n{title}; each cell: {' / '.join(names)}\n")
    print("| instances | " + " | ".join(label for _, label, _ in figures) + " |")
    print("|---" * (len(figures) + 1) + "|")
    first = results[names[0]]
    rows = {"all (pooled)": "all"} | {f"family: {f}": f for f in first["per_family"]}
    for row, key in rows.items():
        blocks = [results[n]["all"] if key == "all" else results[n]["per_family"][key]
                  for n in names]  # fmt: skip
        cells = [" / ".join(f"{b[fig]:.{digits}f}" for b in blocks) for fig, _, digits in figures]
        print(f"| {row} ({blocks[0]['count']}) | " + " | ".join(cells) + " |")


#: The figures the tools that compare settings of one checkpoint print.
SETTING_FIGURES: tuple[Figure, ...] = (
    ("add_auc", "ADD AUC", 2),
    ("add_lt_2cm", "ADD<2cm %", 1),
    ("rot_err_sym_median", "R sym. deg", 1),
    ("rot_err_shape_median", "R shape deg", 1),
    ("mssd_ar", "AR MSSD", 2),
)
