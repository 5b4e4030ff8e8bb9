"""The claims' figures beyond the AUCs on hand-made job outputs: the appearance-aware median
rotation error (a difference of medians, lower is better) and AR MSSD (a difference of means of
the instances' MSSD recalls), and the reading of a job whose outputs lack their columns."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
import torch

from dttd.metrics import functional as F
from dttd.metrics.spec import metric
from dttd.reports.sweep import ClaimSpec, Job, RowSpec, SweepSpec
from dttd.reports.tables import (
    CLAIM_CSV_FIELDS,
    build_claims,
    build_table,
    claims_csv,
    claims_markdown,
    collect,
)

from .fake_jobs import block, write_done_job

N = 120  # test instances per job
SPEC = SweepSpec(
    name="ablation_gff",
    title="GFF ablation",
    rows=(RowSpec("M8P4", (), "M8P4"), RowSpec("M8P4 + GFF", ("+gff=true",), "M8P4 + GFF")),
    published_table="gff",
    claims=(
        ClaimSpec("GFF helps", "M8P4 + GFF", "M8P4"),
        ClaimSpec("GFF hurts", "M8P4", "M8P4 + GFF"),
    ),
)


def _job(row: str, seed: int) -> Job:
    key = f"{'b' if 'GFF' in row else 'a'}{seed}"
    return Job("ablation_gff", row, (), str(seed), ("model=m8p4", f"seed={seed}"), key)


def _columns(seed: int, better: bool) -> dict[str, np.ndarray]:
    """Per-instance rotation errors (deg) and MSSD / diameters (m) of one job: the GFF rows'
    errors are the same instances' scaled down by 0.6-0.95 (smaller rotation errors, more MSSD
    thresholds passed)."""
    rng = np.random.default_rng(seed)
    rot = rng.uniform(2.0, 120.0, N)
    diameter = np.where(np.arange(N) % 3 == 0, 0.08, 0.2)
    mssd = rng.uniform(0.0, 0.7, N) * diameter
    if better:
        scale = np.random.default_rng(100 + seed).uniform(0.6, 0.95, N)
        rot, mssd = rot * scale, mssd * scale
    return {"rot_err_sym_deg": rot, "mssd": mssd, "diameter": diameter}


def _outputs(root, seeds=(0, 1, 2), old: set[str] = frozenset(), drop: tuple[str, ...] = ()):
    """Both rows at ``seeds``; the jobs whose keys are in ``old`` write no ``drop`` columns."""
    jobs, columns = [], {}
    for s in seeds:
        for row, better in (("M8P4", False), ("M8P4 + GFF", True)):
            job = _job(row, s)
            cols = _columns(s, better)
            columns[job.key] = cols
            rng = np.random.default_rng(50 + s)
            add = rng.exponential(0.03, N) * (0.9 if better else 1.0)
            instances = [(float(a), float(a) / 2, 0.2) for a in add]
            written = {
                k: v.tolist() for k, v in cols.items() if job.key not in old or k not in drop
            }
            write_done_job(root, job, block(60.0, 80.0, 10.0, 50.0), instances=instances,
                           columns=written)  # fmt: skip
            jobs.append(job)
    return build_table(SPEC, collect(jobs, root)), columns


def _claim(claims, name: str, key: str):
    return next(c for c in claims if c.claim.claim == name and c.key == key)


def test_the_rotation_claim_is_the_difference_of_medians_and_lower_reads_as_better(tmp_path):
    table, columns = _outputs(tmp_path)
    claims = build_claims(SPEC, table)
    assert [c.key for c in claims if c.claim.claim == "GFF helps"] == [
        "add_auc", "adds_auc", "rot_err_sym_median", "mssd_ar",
    ]  # fmt: skip
    helps = _claim(claims, "GFF helps", "rot_err_sym_median")
    expect = np.mean(
        [
            np.median(columns[f"b{s}"]["rot_err_sym_deg"])
            - np.median(columns[f"a{s}"]["rot_err_sym_deg"])
            for s in range(3)
        ]
    )
    m = helps.measured
    assert m is not None and (m.seeds, m.instances) == (3, N)
    assert m.mean == pytest.approx(expect, abs=1e-4)  # the file's 4 decimals of a degree
    assert m.lo <= m.mean <= m.hi < 0  # GFF's median error is lower
    assert helps.reading == "reproduced" and helps.published is None
    hurts = _claim(claims, "GFF hurts", "rot_err_sym_median")
    assert hurts.measured.mean == pytest.approx(-expect, abs=1e-4)
    assert hurts.reading == "not reproduced (reversed)"


def test_the_ar_mssd_claim_is_the_difference_of_the_metric_codes_ar_mssd(tmp_path):
    table, columns = _outputs(tmp_path)
    claims = build_claims(SPEC, table)

    def ar(key: str) -> float:
        c = columns[key]
        return F.mssd_recall(torch.as_tensor(c["mssd"]), torch.as_tensor(c["diameter"]))

    expect = np.mean([ar(f"b{s}") - ar(f"a{s}") for s in range(3)])
    helps = _claim(claims, "GFF helps", "mssd_ar")
    assert helps.measured is not None and helps.measured.mean == pytest.approx(expect, abs=1e-9)
    assert helps.measured.lo <= expect <= helps.measured.hi and expect > 0
    assert helps.reading == "reproduced"
    assert _claim(claims, "GFF hurts", "mssd_ar").reading == "not reproduced (reversed)"


def test_claim_tables_show_the_new_figures_with_their_labels_and_decimals(tmp_path):
    table, _ = _outputs(tmp_path)
    claims = build_claims(SPEC, table)
    md = claims_markdown("claims", claims)
    rot = _claim(claims, "GFF helps", "rot_err_sym_median").measured
    mssd = _claim(claims, "GFF helps", "mssd_ar").measured
    decimals_rot, decimals_ar = metric("rot_err_sym_median").decimals, metric("mssd_ar").decimals
    rot_cell = (
        f"{rot.mean:+.{decimals_rot}f} [{rot.lo:+.{decimals_rot}f}, {rot.hi:+.{decimals_rot}f}]"
    )
    assert f"| {metric('rot_err_sym_median').label} | not published | {rot_cell} |" in md
    assert f"| {metric('mssd_ar').label} | not published | {mssd.mean:+.{decimals_ar}f} [" in md
    assert "below it for R err sym. median (deg)" in md  # the direction, from the metric table
    lines = list(csv.DictReader(io.StringIO(claims_csv(claims, "ablation_gff"))))
    assert list(lines[0]) == list(CLAIM_CSV_FIELDS)
    rot_line = next(
        x for x in lines if x["claim"] == "GFF helps" and x["figure"] == "rot_err_sym_median"
    )
    assert float(rot_line["difference"]) == pytest.approx(rot.mean, rel=1e-5)
    assert float(rot_line["ci_hi"]) == pytest.approx(rot.hi, rel=1e-5)
    assert rot_line["reading"] == "reproduced" and rot_line["published_difference"] == ""


def test_an_old_job_without_the_columns_says_so_and_keeps_the_other_figures(tmp_path):
    table, _ = _outputs(tmp_path, old={"b1"}, drop=("rot_err_sym_deg", "diameter"))
    claims = build_claims(SPEC, table)
    rot = _claim(claims, "GFF helps", "rot_err_sym_median")
    mssd = _claim(claims, "GFF helps", "mssd_ar")
    assert rot.measured is None and mssd.measured is None
    assert rot.reading == "no per-instance rot_err_sym_deg in this job's outputs (job b1)"
    assert mssd.reading == "no per-instance diameter in this job's outputs (job b1)"
    assert _claim(claims, "GFF helps", "add_auc").reading == "reproduced"  # the AUCs stay
    md = claims_markdown("claims", claims)
    assert "not measured" in md and "no per-instance diameter in this job's outputs" in md


def test_the_growth_of_a_rotation_advantage_reads_a_fall_as_reproduced(tmp_path):
    key = "data.synthetic.lidar.strength"
    spec = SweepSpec(name="noise", title="noise", rows=(RowSpec("A"), RowSpec("B")),
                     claims=(ClaimSpec("A beats B, more with noise", "A", "B", key),))  # fmt: skip
    jobs = []
    for strength, factor in (("0.03", 0.98), ("2.0", 0.6)):
        for s in range(2):
            cols = _columns(s + 7 * len(strength), better=False)
            for row, f in (("A", factor), ("B", 1.0)):
                job = Job("noise", row, ((key, strength),), str(s), (), f"{row}{strength}{s}")
                written = {**cols, "rot_err_sym_deg": cols["rot_err_sym_deg"] * f}
                write_done_job(tmp_path, job, block(50, 80, 1, 1), instances=[(0.01, 0.01, 0.2)] * N,
                               columns={k: v.tolist() for k, v in written.items()})  # fmt: skip
                jobs.append(job)
    claims = build_claims(spec, build_table(spec, collect(jobs, tmp_path)))
    growth = next(c for c in claims if " vs " in c.where and c.key == "rot_err_sym_median")
    assert growth.measured is not None and growth.measured.hi < 0
    assert growth.reading == "reproduced"
