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
def _figures_table(sets: Mapping[str, Mapping[str, Any]]) -> Table:
    """One table: each evaluation set's model figures beside its baseline (``{label: summary}``;
    a single set has the label ``""``)."""
    single = list(sets) == [""]
    title = "Test split" if single else "Test splits (" + ", ".join(sets) + ")"
    table = Table(title=f"{title}, all objects pooled (AUC x100, rates in %, errors in deg and m)")
    table.add_column("figure")
    columns: list[tuple[dict, str]] = []
    for label, summary in sets.items():
        prefix = "" if single else f"{label}: "
        columns.append((summary["results"]["all"], f"{prefix}model"))
        baseline = (summary.get("baseline") or {}).get("all")
        if baseline:
            columns.append((baseline, f"{prefix}baseline" if not single else
                            "baseline: centroid + identity R"))  # fmt: skip
    for _, name in columns:
        table.add_column(name, justify="right")
    for key in _SUMMARY_KEYS:
        spec = metric(key)
        table.add_row(spec.label, *(_fmt(values.get(key), spec.decimals) for values, _ in columns))
    table.add_row("instances", *(str(values.get("count", "-")) for values, _ in columns))
    return table


def print_summary(
    *,
    output_dir: str | Path,
    checkpoints: Mapping[str, str | None],
    test_summary: Mapping[str, Any] | None,
    extra_paths: Sequence[tuple[str, str]] = (),
) -> None:
    """The end-of-run summary: figures (model beside baseline) and where every output is."""
    console = rich.get_console()
    sets = dict(test_summary.get("sets") or {}) if test_summary is not None else {}
    if test_summary is not None and not sets:
        sets = {"": test_summary}
    if sets:
        console.print(_figures_table(sets))
    lines = [f"outputs      {output_dir}"]
    lines += [f"{name:<12} {path}" for name, path in checkpoints.items() if path]
    for label, summary in sets.items():
        if "paths" in summary:
            paths = summary["paths"]
            suffix = f" ({label})" if label else ""
            lines.append(f"{'tables':<12} {Path(paths['per_object_md']).parent}/{suffix}")
            lines.append(f"{'metrics':<12} {paths['metrics']}{suffix}")
    lines += [f"{name:<12} {path}" for name, path in extra_paths]
    console.print("\n".join(lines))
