"""The paper's claims of a sweep (``claims:`` in its file) as paired differences on the same
seeds and test instances, each with its interval, the paper's own difference and a verdict.

Every claim is read on the figures of :data:`CLAIM_KEYS`, each from its per-instance column
(:data:`dttd.reports.stats.FIGURE_COLUMNS`); a job whose outputs lack a figure's column (written
before it existed) gives that figure a reading that says so, and the other figures stay."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from dttd.metrics.spec import PAPER_KEYS, metric
from dttd.reports.formatting import markdown_section, short_key
from dttd.reports.results import JobResult, Table, TableRow
from dttd.reports.stats import (
    DERIVED_COLUMNS,
    FIGURE_COLUMNS,
    Interval,
    align_runs,
    bootstrap_difference,
    bootstrap_difference_of_differences,
    verdict,
)
from dttd.reports.sweep import ClaimSpec, SweepSpec

# --------------------------------------------------------------------------------------------
# The paper's claims: paired differences on the same seeds and test instances
# --------------------------------------------------------------------------------------------
#: The figures every claim is read on: the paper's two AUCs, the median rotation error up to
#: the objects' appearance symmetries (degrees, lower is better: the difference of the two rows'
#: medians) and BOP's AR MSSD (the mean of the instances' MSSD recalls). Labels, decimals and
#: the direction of each come from :mod:`dttd.metrics.spec`.
CLAIM_KEYS: tuple[str, ...] = ("add_auc", "adds_auc", "rot_err_sym_median", "mssd_ar")


@dataclass
class ClaimResult:
    """One claim at one swept value (or its growth across values) on one figure."""

    claim: ClaimSpec
    where: str  # "strength=1.0", "" (no swept value), "strength 2.0 vs 0.03" (growth)
    key: str
    published: float | None  # the paper's better - than, where it publishes both rows
    measured: Interval | None
    reading: str  # the verdict, or why nothing was measured


@dataclass
class _Pair:
    """The per-instance columns of the seeds both rows finished, aligned on the same instances:
    ``runs_a[s]`` and ``runs_b[s]`` share a seed; ``jobs`` are their jobs, ``runs_a`` first."""

    runs_a: list[dict]
    runs_b: list[dict]
    jobs: list[JobResult]


def _paired(a: TableRow | None, b: TableRow | None) -> _Pair | str:
    """Aligned per-instance runs of the seeds both rows finished, or why there are none."""
    if a is None or b is None:
        return "row not in this sweep's results"
    seeds_a = {r.job.seed: r for r in a.finished}
    seeds_b = {r.job.seed: r for r in b.finished}
    seeds = [s for s in seeds_a if s in seeds_b]
    if not seeds:
        return "no seed finished for both rows"
    jobs = [seeds_a[s] for s in seeds] + [seeds_b[s] for s in seeds]
    runs = [r.instances for r in jobs]
    present = [run for run in runs if run is not None]
    if len(present) != len(runs):
        return "a job wrote no per-instance figures"
    try:
        aligned = align_runs(present, f"{a.label} vs {b.label}")
    except ValueError as err:
        return str(err)
    return _Pair(aligned[: len(seeds)], aligned[len(seeds) :], jobs)


def _lacking(pairs: Sequence[_Pair], key: str) -> str | None:
    """Why figure ``key`` cannot be read on ``pairs`` (the first job whose outputs lack its
    per-instance column, by the file's columns it needs), or None where every job has it."""
    column = FIGURE_COLUMNS[key]
    for pair in pairs:
        for job, run in zip(pair.jobs, [*pair.runs_a, *pair.runs_b]):
            if column not in run:
                sources = DERIVED_COLUMNS.get(column, (column,))
                what = " and ".join(c for c in sources if c not in run) or column
                return f"no per-instance {what} in this job's outputs (job {job.job.key})"
    return None


def _published_difference(a: TableRow | None, b: TableRow | None, key: str) -> float | None:
    if a is None or b is None or not a.published or not b.published:
        return None
    if key not in a.published or key not in b.published:
        return None
    return float(a.published[key]) - float(b.published[key])


def _where(params: Sequence[tuple[str, str]]) -> str:
    return " ".join(f"{short_key(k)}={v}" for k, v in params)


def _numeric(value: str | None) -> float:
    if value is None:
        return math.nan
    try:
        return float(value)
    except ValueError:
        return math.nan


def build_claims(spec: SweepSpec, table: Table) -> list[ClaimResult]:
    """Every claim of ``spec`` at every swept value of ``table``, and its growth if asked."""
    rows = {(row.label, row.params): row for row in table.method_rows}
    groups = list(dict.fromkeys(row.params for row in table.method_rows))
    out: list[ClaimResult] = []
    for claim in spec.claims:
        for params in groups:
            a, b = rows.get((claim.better, params)), rows.get((claim.than, params))
            pair = _paired(a, b)
            for key in CLAIM_KEYS:
                higher = metric(key).higher_is_better is not False
                published = _published_difference(a, b, key)
                reason = pair if isinstance(pair, str) else _lacking([pair], key)
                if reason is not None or isinstance(pair, str):
                    out.append(
                        ClaimResult(claim, _where(params), key, published, None, str(reason))
                    )
                    continue
                interval = bootstrap_difference(pair.runs_a, pair.runs_b, key)
                out.append(
                    ClaimResult(
                        claim, _where(params), key, published, interval, verdict(interval, higher)
                    )
                )
        if claim.grows_with:
            out += _growth(claim, rows, groups)
    return out


def _growth(
    claim: ClaimSpec, rows: Mapping[tuple, TableRow], groups: Sequence[tuple]
) -> list[ClaimResult]:
    """``(better - than)`` at the largest value of ``claim.grows_with`` minus at the smallest."""
    key_name = claim.grows_with
    valued = [(g, dict(g).get(key_name)) for g in groups if dict(g).get(key_name) is not None]
    valued = [(g, v) for g, v in valued if math.isfinite(_numeric(v))]
    if len(valued) < 2:
        return []
    (low, low_value), (high, high_value) = (
        min(valued, key=lambda gv: _numeric(gv[1])),
        max(valued, key=lambda gv: _numeric(gv[1])),
    )
    where = f"{short_key(key_name or '')} {high_value} vs {low_value}"
    pair_high = _paired(rows.get((claim.better, high)), rows.get((claim.than, high)))
    pair_low = _paired(rows.get((claim.better, low)), rows.get((claim.than, low)))
    out = []
    for key in CLAIM_KEYS:
        higher = metric(key).higher_is_better is not False
        if isinstance(pair_high, str) or isinstance(pair_low, str):
            reason = pair_high if isinstance(pair_high, str) else pair_low
            out.append(ClaimResult(claim, where, key, None, None, str(reason)))
            continue
        if len(pair_high.runs_a) != len(pair_low.runs_a):
            reason = "different seeds finished at the two values"
            out.append(ClaimResult(claim, where, key, None, None, reason))
            continue
        lacking = _lacking([pair_high, pair_low], key)
        if lacking is not None:
            out.append(ClaimResult(claim, where, key, None, None, lacking))
            continue
        interval = bootstrap_difference_of_differences(
            (pair_high.runs_a, pair_high.runs_b), (pair_low.runs_a, pair_low.runs_b), key
        )
        out.append(ClaimResult(claim, where, key, None, interval, verdict(interval, higher)))
    return out


def _claim_cells(results: Sequence[ClaimResult]) -> tuple[list[str], list[list[str]]]:
    headers = [
        "claim", "at", "figure", "paper: difference (published)",
        "measured: difference [95 % interval]", "seeds paired", "reading",
    ]  # fmt: skip
    body = []
    for r in results:
        growth = " (growth)" if " vs " in r.where else ""
        d = metric(r.key).decimals
        published = "not published" if r.published is None else f"{r.published:+.{d}f}"
        if r.measured is None:
            measured, seeds = "not measured", ""
        else:
            m = r.measured
            measured = f"{m.mean:+.{d}f} [{m.lo:+.{d}f}, {m.hi:+.{d}f}]"
            seeds = str(m.seeds)
        body.append(
            [
                r.claim.claim + growth, r.where or "-", metric(r.key).label, published,
                measured, seeds, r.reading,
            ]
        )  # fmt: skip
    return headers, body


def _labels(higher: bool) -> str:
    return ", ".join(
        metric(k).label for k in CLAIM_KEYS if (metric(k).higher_is_better is not False) == higher
    )


CLAIMS_NOTE = (
    "Each claim reads better - than on the same seeds and the same test instances (a paired "
    "difference; growth: the difference at the largest swept value minus at the smallest), on "
    f"{', '.join(metric(k).label for k in CLAIM_KEYS)} (R err sym.: the rotation error minimal "
    "over each object's appearance symmetries; a median's difference is that of the two rows' "
    "medians, AR MSSD's that of the means of the instances' MSSD recalls). Interval: 95 %, "
    "bootstrap over seeds and test instances (2000 draws, seeds and instances resampled together "
    "for both rows). Reading: reproduced (the interval lies on the better side of 0: above it "
    f"for {_labels(True)}; below it for {_labels(False)}), not reproduced (reversed: on the "
    "other side), within noise (undecided: it includes 0); no per-instance ... (the job's "
    "outputs lack a column the figure is computed from). The paper's difference comes from its "
    "DTTD-Mobile tables; it publishes none for growth or for "
    f"{', '.join(metric(k).label for k in CLAIM_KEYS if k not in PAPER_KEYS)}."
)


def claims_markdown(title: str, results: Sequence[ClaimResult]) -> str:
    headers, body = _claim_cells(results)
    return markdown_section(title, headers, body, [CLAIMS_NOTE])


#: The columns of a claims CSV (:func:`claims_csv`).
CLAIM_CSV_FIELDS: tuple[str, ...] = (
    "table", "claim", "better", "than", "at", "growth", "figure", "published_difference",
    "difference", "ci_lo", "ci_hi", "seeds", "instances", "reading",
)  # fmt: skip


def claims_csv(results: Sequence[ClaimResult], table_name: str = "") -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CLAIM_CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for r in results:
        m = r.measured
        writer.writerow(
            {
                "table": table_name,
                "claim": r.claim.claim,
                "better": r.claim.better,
                "than": r.claim.than,
                "at": r.where,
                "growth": " vs " in r.where,
                "figure": r.key,
                "published_difference": "" if r.published is None else f"{r.published:.4g}",
                "difference": "" if m is None else f"{m.mean:.6g}",
                "ci_lo": "" if m is None else f"{m.lo:.6g}",
                "ci_hi": "" if m is None else f"{m.hi:.6g}",
                "seeds": "" if m is None else m.seeds,
                "instances": "" if m is None else m.instances,
                "reading": r.reading,
            }
        )
    return out.getvalue()
