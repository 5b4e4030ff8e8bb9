"""Sweep outputs -> paper-style tables (Markdown, LaTeX, CSV), published figures alongside.

Input: the jobs of a sweep (``dttd.reports.sweep.expand``) and their run directories, which hold
what every training run writes (docs/ARCHITECTURE.md, "Run outputs"): ``test/metrics.json``,
``test/per_object.json``, ``config_resolved.yaml``. One table row = one sweep row crossed with
one value of every swept override other than the seed; its cells are the mean and sample std
(ddof 1) over the seeds that finished. A failed, interrupted or missing job never disappears:
its row says so (with the file to look at), and the other jobs' figures stay.

This module writes a table's files and is the one import of the table API; its parts live
beside it: ``results`` (reading job outputs, the table model), ``formatting`` (Markdown, LaTeX,
CSV), ``claims`` (paired differences, verdicts), ``per_object`` (Table 2 and YCB-Video layouts).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from dttd.reports.claims import (  # noqa: F401  (the table API, one import)
    CLAIM_CSV_FIELDS,
    ClaimResult,
    build_claims,
    claims_csv,
    claims_markdown,
)
from dttd.reports.formatting import (  # noqa: F401
    csv_fields,
    markdown_table,
    to_csv,
    to_latex,
    to_markdown,
)
from dttd.reports.per_object import (
    PerObjectTable,
    build_per_object_table,
    is_ycb_video,
    per_object_csv,
    per_object_latex,
    per_object_markdown,
    ycb_csv,
    ycb_markdown,
)
from dttd.reports.results import (  # noqa: F401
    BASELINE_LABEL,
    EXTRA_METRICS,
    JobResult,
    Table,
    TableRow,
    build_table,
    collect,
    mean_std,
    provenance,
)
from dttd.utils.io import atomic_write_text

__all__ = [
    "ClaimResult",
    "JobResult",
    "PerObjectTable",
    "Table",
    "TableRow",
    "build_claims",
    "build_per_object_table",
    "build_table",
    "collect",
    "write_table_files",
]


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def _write(path: Path, text: str) -> Path:
    return atomic_write_text(path, text)


def write_table_files(
    table: Table,
    out_dir: str | os.PathLike,
    per_object: bool = True,
    claims: Sequence[ClaimResult] = (),
) -> list[Path]:
    """``<out>/<name>.{md,tex,csv}`` (``<name>_claims.{md,csv}`` for a sweep with claims,
    ``<name>_per_object.*``; for a table whose jobs all ran
    on YCB-Video also ``<name>_ycb_video.{md,csv}``, ADD-S AUC and ADD-S < 2 cm per object with the
    published figures); returns the paths."""
    out = Path(out_dir)
    paths = [
        _write(out / f"{table.name}.md", to_markdown(table)),
        _write(out / f"{table.name}.tex", to_latex(table)),
        _write(out / f"{table.name}.csv", to_csv(table)),
    ]
    if claims:
        paths += [
            _write(out / f"{table.name}_claims.md", claims_markdown(table.title, claims)),
            _write(out / f"{table.name}_claims.csv", claims_csv(claims, table.name)),
        ]
    if per_object:
        t = build_per_object_table(table)
        paths += [
            _write(out / f"{t.name}.md", per_object_markdown(t)),
            _write(out / f"{t.name}.tex", per_object_latex(t)),
            _write(out / f"{t.name}.csv", per_object_csv(t)),
        ]
    if is_ycb_video(table):
        t = build_per_object_table(table)
        t.name, t.title = f"{table.name}_ycb_video", f"{table.title}: YCB-Video convention"
        paths += [
            _write(out / f"{t.name}.md", ycb_markdown(t)),
            _write(out / f"{t.name}.csv", ycb_csv(t)),
        ]
    return paths
