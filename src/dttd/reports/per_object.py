"""Per-object tables: the paper's Table 2 layout (objects as rows, variants as columns, each
object's depth-ADD), and the YCB-Video convention (ADD-S AUC and ADD-S < 2 cm per object)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

from dttd.reports.formatting import format_mean_std, latex_table, markdown_section, short_key
from dttd.reports.published import (
    DTTD_MOBILE_OBJECTS,
    PUBLISHED_MAIN_COMPARISON,
    PUBLISHED_SOURCE,
    PUBLISHED_YCB_VIDEO,
)
from dttd.reports.results import Table, TableRow, mean_std

# --------------------------------------------------------------------------------------------
# Per-object table (paper Table 2 layout)
# --------------------------------------------------------------------------------------------
_SUMMARY_ROWS = ("all (pooled)", "mean of objects")


def _object_order(names: Sequence[str]) -> list[str]:
    """The rows of a per-object table: all 18 DTTD-Mobile objects in id order when the results
    name any of them (an object without test instances keeps its row, as in the paper's
    Table 2), then any other names alphabetically."""
    rank = {name: obj_id for obj_id, name in DTTD_MOBILE_OBJECTS.items()}
    pool = set(names) | set(rank) if any(n in rank for n in names) else names
    return sorted(pool, key=lambda n: (rank.get(n, math.inf), n))


@dataclass
class PerObjectTable:
    """Objects x variants: depth-ADD, then ADD AUC and ADD-S AUC per variant (seed means)."""

    name: str
    title: str
    variants: list[TableRow]
    objects: list[str]
    provenance: list[str]

    def cell(self, row: TableRow, obj: str, key: str) -> tuple[float | None, float | None]:
        values = []
        for r in row.finished:
            for entry in r.per_object or []:
                if entry.get("object") == obj:
                    values.append(entry.get(key))
        return mean_std(values)


def build_per_object_table(table: Table) -> PerObjectTable:
    """The per-object view of ``table``'s rows (rows with swept values are labelled by them)."""
    names: set[str] = set()
    for row in table.method_rows:
        for r in row.finished:
            names.update(e.get("object") for e in r.per_object or [] if e.get("object"))
    objects = _object_order([n for n in names if n not in _SUMMARY_ROWS])
    objects += [n for n in _SUMMARY_ROWS if n in names]
    return PerObjectTable(
        name=f"{table.name}_per_object",
        title=f"{table.title}: per object",
        variants=table.method_rows,
        objects=objects,
        provenance=table.provenance,
    )


def _variant_name(row: TableRow) -> str:
    params = " ".join(f"{short_key(k)}={v}" for k, v in row.params)
    return f"{row.label} {params}".strip()


def _variant_cells(t: PerObjectTable, obj: str, keys: Sequence[str], pm: str) -> list[str]:
    """``obj``'s seed mean ± std of each of ``keys`` for every variant (or the variant's state)."""
    cells = []
    for row in t.variants:
        for key in keys:
            if not row.finished:
                cells.append(row.state)
            else:
                cells.append(format_mean_std(*t.cell(row, obj, key), pm=pm) or "no instances")
    return cells


def _csv_text(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(headers)
    writer.writerows(body)
    return out.getvalue()


def _per_object_cells(t: PerObjectTable, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["object", "depth-ADD (m)"]
    for row in t.variants:
        headers += [f"{_variant_name(row)}: ADD AUC", f"{_variant_name(row)}: ADD-S AUC"]
    body = []
    for obj in t.objects:
        depth = mean_std([t.cell(row, obj, "depth_add")[0] for row in t.variants])[0]
        cells = [obj, format_mean_std(depth, None, digits=4) or "n/a"]
        body.append(cells + _variant_cells(t, obj, ("add_auc", "adds_auc"), pm))
    add, adds = PUBLISHED_MAIN_COMPARISON["DTTDNet"]
    body.append(
        ["DTTDNet, mean of 18 objects (published)", ""]
        + [f"{add:.2f}", f"{adds:.2f}"] * len(t.variants)
    )
    return headers, body


def per_object_markdown(t: PerObjectTable) -> str:
    headers, body = _per_object_cells(t)
    notes = [
        "Per-object ADD / ADD-S AUC (x100), mean ± sample std over seeds; depth-ADD: mean "
        "|measured - reference depth| under the mask, metres, averaged over the variants' runs.",
        "The last line repeats, under every variant, the PUBLISHED DTTDNet average over the 18 "
        f"DTTD-Mobile objects ({PUBLISHED_SOURCE}); the paper's per-object figures are not "
        "reproduced here.",
        *t.provenance,
    ]
    return markdown_section(t.title, headers, body, notes)


def per_object_latex(t: PerObjectTable) -> str:
    headers, body = _per_object_cells(t)
    caption = " ".join([t.title + ".", "Last line: published DTTDNet average.", *t.provenance])
    return latex_table(headers, body, caption, t.name)


def per_object_csv(t: PerObjectTable) -> str:
    return _csv_text(*_per_object_cells(t, pm="±"))


# --------------------------------------------------------------------------------------------
# YCB-Video-style table (ADD-S AUC and ADD-S < 2 cm per object, the DenseFusion convention)
# --------------------------------------------------------------------------------------------
def is_ycb_video(table: Table) -> bool:
    """Whether every finished job of ``table`` trained and tested on YCB-Video (``data.source``)."""
    sources = {
        ((r.config or {}).get("data") or {}).get("source")
        for row in table.method_rows
        for r in row.finished
    }
    return sources == {"ycb_video"}


def _ycb_cells(t: PerObjectTable, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["object"]
    for row in t.variants:
        headers += [f"{_variant_name(row)}: ADD-S AUC", f"{_variant_name(row)}: ADD-S < 2 cm (%)"]
    body = []
    for obj in t.objects:
        body.append([obj, *_variant_cells(t, obj, ("adds_auc", "adds_lt_2cm"), pm)])
    return headers, body


def _ycb_published_body() -> list[list[str]]:
    return [
        [f"{method} (published)", f"{f['adds_auc']:.2f}", f"{f['adds_lt_2cm']:.2f}"]
        for method, f in PUBLISHED_YCB_VIDEO.items()
    ]


def ycb_markdown(t: PerObjectTable) -> str:
    headers, body = _ycb_cells(t)
    notes = [
        "YCB-Video's convention: ADD-S (nearest-neighbour distance) for every object, its AUC up "
        "to 0.1 m (x100) and the share below 2 cm; mean ± sample std over seeds.",
        *t.provenance,
    ]
    measured = markdown_section(t.title, headers, body, notes)
    published = markdown_section(
        "Published, YCB-Video test set, all objects, without refinement",
        ["method", "ADD-S AUC", "ADD-S < 2 cm (%)"],
        _ycb_published_body(),
        ["DTTDNet: the DTTDNet paper; DenseFusion: its own paper (per-pixel fusion)."],
    )
    return measured + "\n" + published


def ycb_csv(t: PerObjectTable) -> str:
    headers, body = _ycb_cells(t, pm="±")
    published = [line + [""] * (len(headers) - len(line)) for line in _ycb_published_body()]
    return _csv_text(headers, [*body, *published])
