"""The table of reported figures: one row per figure a PoseMetrics block holds.

Everything that logs, tabulates or compares figures reads this table: the Lightning module (what
is logged per stage), the run's test outputs (per-object table, comparison), the end-of-run
console summary and the sweep tables. Adding a figure = its function in
:mod:`dttd.metrics.functional` / :class:`~dttd.metrics.pose.PoseMetrics` + one row here.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "METRICS",
    "PAPER_KEYS",
    "SWEEP_EXTRA_KEYS",
    "MetricSpec",
    "logged_keys",
    "metric",
    "table_keys",
]


@dataclass(frozen=True)
class MetricSpec:
    """One reported figure.

    key: its name in a PoseMetrics block (``compute()["all"][key]``).
    label: the column header.
    decimals: digits shown in tables.
    unit: ``"x100"`` (AUC), ``"%"``, ``"deg"``, ``"m"``, ``""`` (a count).
    higher_is_better: ``True`` for accuracies, ``False`` for errors, ``None`` where neither
        (instance counts, the data's depth-ADD).
    logged: logged per stage (``val/<key>``, ``test/<key>``) by the Lightning module.
    per_object: a column of the per-object table (``per_object.{md,csv,json}``); the
        model-vs-baseline comparison shows the per-object columns that have a direction.
    """

    key: str
    label: str
    decimals: int
    unit: str
    higher_is_better: bool | None
    logged: bool = True
    per_object: bool = True


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("count", "instances", 0, "", None, logged=False),
    MetricSpec("add_auc", "ADD AUC", 2, "x100", True),
    MetricSpec("adds_auc", "ADD-S AUC", 2, "x100", True),
    MetricSpec("add_or_adds_auc", "ADD(S) AUC", 2, "x100", True),
    MetricSpec("add_lt_1cm", "ADD <1cm", 2, "%", True),
    MetricSpec("add_lt_2cm", "ADD <2cm", 2, "%", True),
    MetricSpec("adds_lt_1cm", "ADD-S <1cm", 2, "%", True),
    MetricSpec("adds_lt_2cm", "ADD-S <2cm", 2, "%", True),
    MetricSpec("add_or_adds_lt_1cm", "ADD(S) <1cm", 2, "%", True, per_object=False),
    MetricSpec("add_or_adds_lt_2cm", "ADD(S) <2cm", 2, "%", True, per_object=False),
    MetricSpec("rot_err_median", "R err median (deg)", 1, "deg", False),
    MetricSpec("rot_err_sym_median", "R err sym. median (deg)", 1, "deg", False),
    MetricSpec("rot_err_shape_median", "R err shape-sym. median (deg)", 1, "deg", False),
    MetricSpec("trans_err_median", "t err median (m)", 4, "m", False),
    MetricSpec("mssd_ar", "AR MSSD", 2, "x100", True),
    # Test stage only, with the cameras and depth images of the test frames (docs/BOP_SCORES.md).
    MetricSpec("mspd_ar", "AR MSPD", 2, "x100", True),
    MetricSpec("vsd_ar", "AR VSD", 2, "x100", True),
    MetricSpec("bop_ar", "AR (BOP)", 2, "x100", True),
    MetricSpec("depth_add", "depth-ADD (m)", 4, "m", None, logged=False),
)

_BY_KEY = {m.key: m for m in METRICS}

#: The four figures the paper's tables publish (``dttd.reports.published``), in its order.
PAPER_KEYS: tuple[str, ...] = ("add_auc", "adds_auc", "add_lt_1cm", "adds_lt_1cm")

#: Measured sweep-table columns beyond the paper's (it publishes none of them): the rotation
#: error that forgives the objects' appearance symmetries, and BOP's average recalls (AR MSSD,
#: AR MSPD, AR VSD and their mean, BOP's AR; a job written before a figure existed shows none).
SWEEP_EXTRA_KEYS: tuple[str, ...] = ("rot_err_sym_median", "mssd_ar", "mspd_ar", "vsd_ar",
                                     "bop_ar")  # fmt: skip


def metric(key: str) -> MetricSpec:
    """The row of ``key``; a ``KeyError`` names the known keys."""
    try:
        return _BY_KEY[key]
    except KeyError:
        raise KeyError(f"unknown metric {key!r}; known: {sorted(_BY_KEY)}") from None


def logged_keys() -> tuple[str, ...]:
    """The figures logged per stage, in table order."""
    return tuple(m.key for m in METRICS if m.logged)


def table_keys() -> tuple[str, ...]:
    """The per-object table's columns, in order."""
    return tuple(m.key for m in METRICS if m.per_object)
