"""Build ``reports/<scale>/`` from a sweep root: every table, every figure, and an index.

Nothing here trains: a job that is not finished shows up as a marked gap in its table, and a
figure that cannot be drawn (no finished job of the kind it needs) is listed in the index with
the reason, while the other files are still written.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dttd.reports.sweep import Job, KeyCache, SweepSpec, assign_keys, expand
from dttd.reports.tables import (
    ClaimResult,
    JobResult,
    Table,
    build_claims,
    build_table,
    claims_csv,
    claims_markdown,
    collect,
    write_table_files,
)

__all__ = ["Report", "build_reports", "expand_all"]

#: Tables with at most this many rows get an accuracy-threshold figure.
MAX_CURVE_ROWS = 8


@dataclass
class Report:
    """What :func:`build_reports` wrote, and what it could not draw (name -> reason)."""

    out_dir: Path
    tables: dict[str, Table] = field(default_factory=dict)
    claims: dict[str, list[ClaimResult]] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)


def expand_all(
    specs: Sequence[SweepSpec],
    scale: str,
    root: str | os.PathLike,
    *,
    extra: Sequence[str] = (),
    replace: Sequence[str] = (),
) -> tuple[list[Job], dict[str, str | None]]:
    """All jobs of ``specs`` with their keys (cached in ``root``), and key -> dataset name."""
    jobs: list[Job] = []
    for spec in specs:
        jobs += expand(spec, scale, extra=extra, replace=replace)
    return assign_keys(jobs, KeyCache(Path(root)))


def _per_instance_paths(results: Sequence[JobResult]) -> list[Path]:
    return [r.directory / "test" / "per_instance.csv" for r in results if r.done]


def _row_name(row) -> str:
    params = " ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in row.params)
    return f"{row.label} {params}".strip()


def _figure(report: Report, name: str, make: Callable[[], object]) -> None:
    """Draw one figure into ``<out>/figures/<name>.{png,pdf}``; record why if it cannot."""
    from dttd.reports.plots import save_figure

    try:
        fig = make()
    except Exception as err:  # a figure must never lose the tables or the other figures
        report.skipped[name] = f"{type(err).__name__}: {err}"
        if os.environ.get("DTTD_REPORTS_DEBUG"):
            traceback.print_exc()
        return
    report.files += save_figure(fig, report.out_dir / "figures" / name)


def _accuracy_figures(report: Report, table: Table) -> None:
    from dttd.reports.plots import accuracy_curves, pooled_instances

    if len(table.method_rows) > MAX_CURVE_ROWS:
        return

    def make():
        series = {
            _row_name(row): pooled_instances(_per_instance_paths(row.results))
            for row in table.method_rows
            if row.finished
        }
        if not series:
            raise ValueError("no finished job")
        fig = accuracy_curves(series)
        fig.suptitle(table.title, fontsize=10)
        return fig

    _figure(report, f"{table.name}_accuracy_curves", make)


def _robustness_figures(report: Report, table: Table) -> None:
    from dttd.reports.plots import pooled_instances, robustness_plot, shadow_plot

    labels = list(dict.fromkeys(row.label for row in table.rows))

    def shadow():
        by_label: dict[str, list] = {}
        for row in table.method_rows:
            by_label.setdefault(row.label, []).extend(row.results)
        series = {
            label: pooled_instances(_per_instance_paths(results))
            for label, results in by_label.items()
            if any(r.done for r in results)
        }
        if not series:
            raise ValueError("no finished job")
        return shadow_plot(series, title=f"{table.title} (all strengths and seeds pooled)")

    def summary():
        points = {}
        for label in labels:
            points[label] = [
                (row.stat("depth_add")[0], row.stat("add_auc")[0], _spread(row, "add_auc"))
                for row in table.rows
                if row.label == label and row.finished
            ]
        if not any(points.values()):
            raise ValueError("no finished job")
        return robustness_plot(points)

    # Named by the table: several sweeps over the noise strength each get their own figures.
    _figure(report, f"{table.name}_shadow_add_vs_depth_add", shadow)
    _figure(report, f"{table.name}_add_auc_vs_depth_add", summary)


def _spread(row, key: str):
    """A row's 95 % bootstrap interval ``(lo, hi)`` where it has one, else its seed std."""
    interval = row.interval(key)
    return (interval.lo, interval.hi) if interval is not None else row.stat(key)[1]


def _gff_job(tables: Sequence[Table]) -> JobResult | None:
    """A finished job of a GFF model (the GFF table's first, else any table's)."""
    ordered = sorted(tables, key=lambda t: t.name != "ablation_gff")
    for table in ordered:
        for row in table.rows:
            for r in row.finished:
                if ((r.config or {}).get("model") or {}).get("gff"):
                    return r
    return None


def _model_figures(report: Report, tables: Sequence[Table]) -> None:
    from dttd.reports.plots import (
        attention_maps,
        capture_gff_tokens,
        first_test_batch,
        gff_token_histogram,
        load_run_model,
    )

    job = _gff_job(tables)
    if job is None:
        for name in ("gff_token_histogram", "attention_maps"):
            report.skipped[name] = "no finished job of a GFF model"
        return
    loaded: dict[str, object] = {}

    def model_and_batch():
        if not loaded:
            net, dm = load_run_model(job.directory)
            loaded.update(net=net, batch=first_test_batch(dm))
        return loaded["net"], loaded["batch"]

    def histogram():
        net, batch = model_and_batch()
        fig = gff_token_histogram(*capture_gff_tokens(net, batch))
        fig.text(0.01, -0.02, f"model: {job.directory}", fontsize=6, color="0.4")
        return fig

    def attention():
        net, batch = model_and_batch()
        fig = attention_maps(net, batch)
        fig.text(0.01, -0.02, f"model: {job.directory}", fontsize=6, color="0.4")
        return fig

    _figure(report, "gff_token_histogram", histogram)
    _figure(report, "attention_maps", attention)


def _all_claims(report: Report, out: Path) -> list[Path]:
    """``claims.{md,csv}``: every sweep's claims in one table (the README's summary)."""
    from dttd.utils.io import atomic_write_text

    every = [c for claims in report.claims.values() for c in claims]
    csv_parts = [claims_csv(c, name) for name, c in report.claims.items() if c]
    header, *_ = csv_parts[0].splitlines()
    lines = [header] + [line for part in csv_parts for line in part.splitlines()[1:]]
    return [
        atomic_write_text(out / "claims.md", claims_markdown("The paper's claims", every)),
        atomic_write_text(out / "claims.csv", "\n".join(lines) + "\n"),
    ]


def _index(report: Report, scale: str, root: Path) -> str:
    lines = [
        f"# Ablation reports ({scale} scale)",
        "",
        f"Sweep outputs: `{root}`. Rebuild without training: `make ablation-tables SCALE={scale}`.",
        "",
        "## Tables",
    ]
    for name, table in report.tables.items():
        states = [row.state for row in table.method_rows]
        gaps = sum(s != "done" for s in states)
        note = f" ({gaps} of {len(states)} rows incomplete)" if gaps else ""
        lines.append(f"- `{name}.md` / `.tex` / `.csv`: {table.title}{note}")
    if any(report.claims.values()):
        lines.append("- `claims.md` / `.csv`: the paper's claims as paired differences")
    lines += ["", "## Figures"]
    lines += [
        f"- `{p.relative_to(report.out_dir)}`"
        for p in report.files
        if p.suffix == ".png" and "figures" in p.parts
    ]
    for name, reason in report.skipped.items():
        lines.append(f"- {name}: not drawn ({reason})")
    return "\n".join(lines) + "\n"


def build_reports(
    specs: Sequence[SweepSpec],
    jobs: Sequence[Job],
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    scale: str,
    *,
    figures: bool = True,
) -> Report:
    """Tables (Markdown, LaTeX, CSV) for every sweep, the figures, and ``README.md``."""
    root, out = Path(root), Path(out_dir)
    report = Report(out)
    results = collect(jobs, root)
    specs = [spec.at(scale) for spec in specs]  # the rows and claims defined at this scale
    for spec in specs:
        table = build_table(spec, results, root)
        report.tables[spec.name] = table
        report.claims[spec.name] = build_claims(spec, table)
        report.files += write_table_files(
            table, out, per_object=spec.per_object, claims=report.claims[spec.name]
        )
    if any(report.claims.values()):
        report.files += _all_claims(report, out)
    if figures:
        for spec in specs:
            table = report.tables[spec.name]
            if any(k.endswith("lidar.strength") for k in table.param_keys):
                _robustness_figures(report, table)
            else:
                _accuracy_figures(report, table)
        _model_figures(report, list(report.tables.values()))
    index = out / "README.md"
    index.write_text(_index(report, scale, root), encoding="utf-8")
    report.files.append(index)
    return report
