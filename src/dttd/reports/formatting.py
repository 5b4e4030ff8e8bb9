"""A :class:`~dttd.reports.results.Table` as Markdown, LaTeX and CSV: mean ± std or the 95 %
interval per cell, the published figure beside it."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from typing import Any

from dttd.reports.published import (
    METRICS,
    PUBLISHED_SOURCE,
)
from dttd.reports.results import EXTRA_METRICS, Table, TableRow
from dttd.reports.stats import (
    Interval,
)


# --------------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------------
def format_mean_std(mean: float | None, std: float | None, digits: int = 2, pm: str = " ± ") -> str:
    if mean is None:
        return ""
    text = f"{mean:.{digits}f}"
    return text + (f"{pm}{std:.{digits}f}" if std is not None else "")


def _fmt_interval(interval: Interval, digits: int = 2, mean: float | None = None) -> str:
    centre = interval.mean if mean is None else mean
    return f"{centre:.{digits}f} [{interval.lo:.{digits}f}, {interval.hi:.{digits}f}]"


def _measured_cell(row: TableRow, key: str, digits: int = 2, pm: str = " ± ") -> str:
    """``mean [95 % interval]`` where the jobs wrote per-instance figures, else ``mean ± std``
    over seeds (e.g. AR MSPD, depth-ADD, the baseline rows; AR MSSD of jobs whose
    ``per_instance.csv`` has no ``diameter``)."""
    if not row.finished:
        return row.state  # failed / incomplete / missing: a marked gap, never an empty cell
    mean, std = row.stat(key)
    interval = row.interval(key)
    if interval is not None:  # the run's own figure (metrics.json) with the interval around it
        return _fmt_interval(interval, digits, mean)
    return format_mean_std(mean, std, digits=digits, pm=pm) or "n/a"


def _published_cell(row: TableRow, key: str) -> str:
    if row.published is None or key not in row.published:
        return "not published"
    return f"{row.published[key]:.2f}"


def short_key(key: str) -> str:
    return key.rsplit(".", 1)[-1]


def _headers_and_cells(table: Table, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["variant", *(short_key(k) for k in table.param_keys)]
    for _, name in METRICS:
        headers.append(name)
        if table.has_published:
            headers.append(f"{name} (published)")
    headers += [name for _, name, _ in EXTRA_METRICS]
    if table.show_depth_add:
        headers.append("depth-ADD (m)")
    headers.append("seeds")
    body = []
    for row in table.rows:
        params = dict(row.params)
        cells = [row.label, *(params.get(k, "") for k in table.param_keys)]
        for key, _ in METRICS:
            cells.append(_measured_cell(row, key, pm=pm))
            if table.has_published:
                cells.append(_published_cell(row, key))
        cells += [_measured_cell(row, key, digits, pm=pm) for key, _, digits in EXTRA_METRICS]
        if table.show_depth_add:
            cells.append(_measured_cell(row, "depth_add", digits=4, pm=pm))
        cells.append(row.status_text())
        body.append(cells)
    return headers, body


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(_md_escape(h) for h in headers) + " |"]
    lines.append("|" + "---|" * len(headers))
    lines += ["| " + " | ".join(_md_escape(c) for c in row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def markdown_section(
    title: str, headers: Sequence[str], body: Sequence[Sequence[str]], notes: Sequence[str]
) -> str:
    """``## title``, the table, then one bullet per note (the layout of every report table)."""
    bullets = "\n".join(f"- {n}" for n in notes)
    return f"## {title}\n\n{markdown_table(headers, body)}\n{bullets}\n"


def _published_note(has_published: bool) -> str:
    if not has_published:
        return "The paper publishes no table for this sweep."
    return (
        f"Columns marked (published) are the PUBLISHED figures of the {PUBLISHED_SOURCE}, "
        "copied from the paper for reference; they were not measured here."
    )


def to_markdown(table: Table) -> str:
    headers, body = _headers_and_cells(table)
    notes = [
        "AUC: ADD / ADD-S area under the accuracy-threshold curve up to 0.1 m (x100), "
        "all test instances pooled; <1cm: percent of instances. R err sym.: median rotation "
        "error, minimal over each object's appearance symmetries; AR MSSD: BOP's average recall "
        "of the maximum symmetry-aware surface distance (thresholds 5-50 % of the diameter).",
        _published_note(table.has_published),
        *table.provenance,
    ]
    return markdown_section(table.title, headers, body, notes)


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}",
                  "<": r"$<$", ">": r"$>$", "±": r"$\pm$"}  # fmt: skip


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(c, c) for c in str(text))


def latex_table(
    headers: Sequence[str], body: Sequence[Sequence[str]], caption: str, label: str
) -> str:
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\small",
        r"\begin{tabular}{l" + "r" * (len(headers) - 2) + "l}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in headers) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(latex_escape(c) for c in row) + r" \\" for row in body]
    lines += [
        r"\bottomrule",
        r"\end{tabular}",
        r"\caption{" + latex_escape(caption) + "}",
        r"\label{tab:" + label + "}",
        r"\end{table}",
    ]
    return "\n".join(lines) + "\n"


def to_latex(table: Table) -> str:
    """A booktabs table; the caption carries the published-figures note and the provenance."""
    headers, body = _headers_and_cells(table)
    caption = " ".join([table.title + ".", _published_note(table.has_published), *table.provenance])
    return latex_table(headers, body, caption, table.name)


def csv_fields(param_keys: Sequence[str], has_published: bool) -> list[str]:
    """The columns of a table's CSV (:func:`to_csv`), in order."""
    fields = ["table", "variant", *param_keys, "seeds_finished", "seeds_expected", "state"]
    for key, _ in METRICS:
        fields += [f"{key}_mean", f"{key}_std", f"{key}_ci_lo", f"{key}_ci_hi"]
        if has_published:
            fields.append(f"{key}_published")
    for key, _, _ in EXTRA_METRICS:
        fields += [f"{key}_mean", f"{key}_std", f"{key}_ci_lo", f"{key}_ci_hi"]
    return [*fields, "depth_add_mean", "depth_add_std", "status", "provenance"]


def to_csv(table: Table) -> str:
    """Long-form CSV: one line per row, mean and std per metric, published figures, status."""
    out = io.StringIO()
    fields = csv_fields(table.param_keys, table.has_published)
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in table.rows:
        line: dict[str, Any] = {
            "table": table.name,
            "variant": row.label,
            **dict(row.params),
            "seeds_finished": len(row.finished),
            "seeds_expected": len(row.results),
            "state": row.state,
            "status": row.status_text(),
            "provenance": " ".join(table.provenance),
        }
        extra = [(key, name) for key, name, _ in EXTRA_METRICS]
        for key, _ in (*METRICS, *extra, ("depth_add", "")):
            mean, std = row.stat(key)
            line[f"{key}_mean"] = "" if mean is None else f"{mean:.6g}"
            line[f"{key}_std"] = "" if std is None else f"{std:.6g}"
            if key != "depth_add":
                interval = row.interval(key) if row.finished else None
                line[f"{key}_ci_lo"] = "" if interval is None else f"{interval.lo:.6g}"
                line[f"{key}_ci_hi"] = "" if interval is None else f"{interval.hi:.6g}"
            if table.has_published and key in dict(METRICS):
                published = (row.published or {}).get(key)
                line[f"{key}_published"] = "" if published is None else published
        writer.writerow(line)
    return out.getvalue()
