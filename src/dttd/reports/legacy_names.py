"""Figure and column names of run outputs written before a rename, mapped to today's names.

The reports read jobs' ``test/metrics.json``, ``test/per_object.json`` and
``test/per_instance.csv`` as they lie on disk, which may be older than the code. Every such reader
passes what it read through :func:`upgrade_keys` (nested ``metrics.json`` blocks, per-object rows)
or :func:`upgrade_columns` (per-instance columns), so the rest of the reports only know the
current names.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["LEGACY_NAMES", "current_name", "upgrade_columns", "upgrade_keys"]

#: old name -> current name. ADD(S) (ADD-S for the symmetric objects, ADD for the others) was
#: called ``add_s``, too easily read as ADD-S (``adds``, nearest neighbour for every object); it
#: is ``add_or_adds`` since. Outputs written before that rename (per-instance column ``add_s``,
#: figure keys ``add_s_auc``, ``add_s_lt_1cm``, ``add_s_lt_2cm``) still load, under the new names.
LEGACY_NAMES: dict[str, str] = {
    "add_s": "add_or_adds",
    "add_s_auc": "add_or_adds_auc",
    "add_s_lt_1cm": "add_or_adds_lt_1cm",
    "add_s_lt_2cm": "add_or_adds_lt_2cm",
}


def current_name(name: str) -> str:
    """``name`` as the code calls it now (unchanged unless it is a key of :data:`LEGACY_NAMES`)."""
    return LEGACY_NAMES.get(name, name)


def upgrade_columns(columns: Mapping[str, Any]) -> dict[str, Any]:
    """A per-instance file's ``{column: values}`` with old column names replaced (order kept; a
    column under its current name wins over the same column under its old one)."""
    out: dict[str, Any] = {}
    for name, values in columns.items():
        new = current_name(name)
        if new != name and new in columns:
            continue
        out[new] = values
    return out


def upgrade_keys(value: Any) -> Any:
    """``value`` read from JSON (dicts, lists, scalars) with every dict key that is an old figure
    name replaced, at any depth (``all``, ``per_object.<name>``, ``baseline.all``, per-object
    rows, ...); a key under its current name wins over the same key under its old one."""
    if isinstance(value, Mapping):
        return upgrade_columns({k: upgrade_keys(v) for k, v in value.items()})
    if isinstance(value, list):
        return [upgrade_keys(v) for v in value]
    return value
