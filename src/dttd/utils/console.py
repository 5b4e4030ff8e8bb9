"""Console output of the entry points: the config tree, the preset banner, the final summary."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import rich
import rich.syntax
import rich.tree
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf
from rich.table import Table

from dttd.metrics.spec import metric

__all__ = ["print_config_tree", "print_preset", "print_summary"]

#: The end-of-run summary's figures (the full set is in the run's test/comparison.md).
_SUMMARY_KEYS = (
    "add_auc", "adds_auc", "add_lt_1cm", "add_lt_2cm", "adds_lt_1cm", "adds_lt_2cm",
    "rot_err_median", "rot_err_sym_median", "trans_err_median",
)  # fmt: skip

_ORDER = ("preset", "model", "cdl", "data", "trainer", "optim", "loss", "callbacks", "logger")


@rank_zero_only
def print_config_tree(cfg: DictConfig, save_to: str | Path | None = None) -> None:
    """Print the composed config (resolved) as a tree; optionally save the plain text too."""
    tree = rich.tree.Tree("CONFIG", style="dim", guide_style="dim")
    keys = [k for k in _ORDER if k in cfg] + [k for k in cfg if k not in _ORDER and k != "hydra"]
    for key in keys:
        branch = tree.add(str(key), style="bold", guide_style="dim")
        node = cfg[key]
        text = OmegaConf.to_yaml(node, resolve=True) if isinstance(node, DictConfig) else str(node)
        branch.add(rich.syntax.Syntax(text, "yaml", theme="ansi_dark", background_color="default"))
    rich.print(tree)
    if save_to is not None:
        with open(save_to, "w", encoding="utf-8") as f:
            rich.print(tree, file=f)


@rank_zero_only
def print_preset(cfg: DictConfig) -> None:
    from dttd.models.contract import model_label

    model = cast(dict[str, Any], OmegaConf.to_container(cfg.model, resolve=True))
    rich.print(
        f"[bold]Preset:[/bold] {cfg.preset} ({cfg.preset_description}) | "
        f"model {model_label(model)}, N {model.get('num_points')}"
    )


def _fmt(value: Any, decimals: int = 2, sign: str = "") -> str:
    return "-" if value is None else f"{float(value):{sign}.{decimals}f}"


@rank_zero_only
def print_summary(
    *,
    output_dir: str | Path,
    checkpoints: Mapping[str, str | None],
    test_summary: Mapping[str, Any] | None,
    extra_paths: Sequence[tuple[str, str]] = (),
) -> None:
    """The end-of-run summary: figures (model beside baseline) and where every output is."""
    console = rich.get_console()
    if test_summary is not None:
        model = test_summary["results"]["all"]
        baseline = test_summary.get("baseline", {}).get("all") if test_summary else None
        table = Table(
            title="Test split, all objects pooled (AUC x100, rates in %, errors in deg and m)"
        )
        table.add_column("figure")
        table.add_column("model", justify="right")
        if baseline:
            table.add_column("baseline: centroid + identity R", justify="right")
            table.add_column("difference", justify="right")
        for key in _SUMMARY_KEYS:
            spec = metric(key)
            row = [spec.label, _fmt(model.get(key), spec.decimals)]
            if baseline:
                b = baseline.get(key)
                diff = None if model.get(key) is None or b is None else model[key] - b
                row += [_fmt(b, spec.decimals), _fmt(diff, spec.decimals, "+")]
            table.add_row(*row)
        table.add_row("instances", str(model.get("count", "-")), *([""] * (2 if baseline else 0)))
        console.print(table)
    lines = [f"outputs      {output_dir}"]
    lines += [f"{name:<12} {path}" for name, path in checkpoints.items() if path]
    if test_summary is not None and "paths" in test_summary:
        paths = test_summary["paths"]
        lines.append(f"{'tables':<12} {Path(paths['per_object_md']).parent}/")
        lines.append(f"{'metrics':<12} {paths['metrics']}")
    lines += [f"{name:<12} {path}" for name, path in extra_paths]
    console.print("\n".join(lines))
