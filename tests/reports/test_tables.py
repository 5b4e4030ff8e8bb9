"""The table builder on hand-made job outputs: means and spreads, published figures beside the
measured ones, and failed / missing jobs shown as marked gaps without losing the others."""

from __future__ import annotations

import csv
import io

import pytest

from dttd.reports.published import PUBLISHED, published_row
from dttd.reports.sweep import Job, RowSpec, SweepSpec
from dttd.reports.tables import (
    build_per_object_table,
    build_table,
    collect,
    mean_std,
    per_object_markdown,
    to_csv,
    to_latex,
    to_markdown,
    write_table_files,
)

from .fake_jobs import block, write_done_job, write_failed_job

SPEC = SweepSpec(
    name="ablation_gff",
    title="GFF ablation",
    rows=(
        RowSpec("M8P4", (), "M8P4"),
        RowSpec("M8P4 + GFF", ("+gff=true",), "M8P4 + GFF"),
        RowSpec("M8P4 no CDL", ("cdl=none",), None),
    ),
    published_table="gff",
)


def _job(row: str, seed: str, key: str) -> Job:
    return Job("ablation_gff", row, (), seed, ("model=m8p4", f"seed={seed}"), key)


@pytest.fixture
def gff_outputs(tmp_path):
    """M8P4: 2 seeds done; M8P4 + GFF: seed 0 done, seed 1 failed; M8P4 no CDL: never run."""
    jobs = [_job("M8P4", "0", "a0"), _job("M8P4", "1", "a1"), _job("M8P4 + GFF", "0", "b0"),
            _job("M8P4 + GFF", "1", "b1"), _job("M8P4 no CDL", "0", "c0"),
            _job("M8P4 no CDL", "1", "c1")]  # fmt: skip
    write_done_job(tmp_path, jobs[0], block(60.0, 80.0, 10.0, 50.0, depth_add=0.2))
    write_done_job(tmp_path, jobs[1], block(64.0, 84.0, 14.0, 54.0, depth_add=0.3))
    write_done_job(tmp_path, jobs[2], block(70.0, 90.0, 20.0, 60.0))
    write_failed_job(tmp_path, jobs[3], returncode=3)
    return tmp_path, jobs


def test_mean_std_is_sample_std_and_ignores_missing():
    mean, std = mean_std([60.0, 64.0, None, float("nan")])
    assert mean == pytest.approx(62.0) and std == pytest.approx(2.8284271, rel=1e-6)
    assert mean_std([5.0]) == (5.0, None)
    assert mean_std([]) == (None, None)


def test_rows_hold_means_spreads_and_marked_gaps(gff_outputs):
    root, jobs = gff_outputs
    table = build_table(SPEC, collect(jobs, root), root)
    by_label = {r.label: r for r in table.rows}
    assert [r.label for r in table.rows] == ["M8P4", "M8P4 + GFF", "M8P4 no CDL"]
    m8p4 = by_label["M8P4"]
    assert m8p4.state == "done" and m8p4.stat("add_auc") == pytest.approx((62.0, 2.8284271))
    assert m8p4.stat("depth_add")[0] == pytest.approx(0.25)
    gff = by_label["M8P4 + GFF"]
    assert gff.state == "partial" and gff.stat("add_auc") == (70.0, None)
    assert "seed=1: failed (exit 3, see" in gff.status_text() and "runner.log" in gff.status_text()
    assert by_label["M8P4 no CDL"].state == "missing"
    assert by_label["M8P4 no CDL"].published is None


def test_markdown_shows_measured_and_published_side_by_side(gff_outputs):
    root, jobs = gff_outputs
    md = to_markdown(build_table(SPEC, collect(jobs, root), root))
    header = md.splitlines()[2]
    assert "| ADD AUC | ADD AUC (published) |" in header and "depth-ADD (m)" in header
    m8p4 = next(line for line in md.splitlines() if line.startswith("| M8P4 |"))
    assert "62.00 ± 2.83" in m8p4 and "72.03" in m8p4 and "2/2 seeds" in m8p4
    gff = next(line for line in md.splitlines() if line.startswith("| M8P4 + GFF |"))
    assert "| 70.00 |" in gff and "73.31" in gff and "1/2 seeds; seed=1: failed" in gff
    missing = next(line for line in md.splitlines() if line.startswith("| M8P4 no CDL |"))
    assert "| missing | not published |" in missing and "0/2 seeds" in missing
    assert "PUBLISHED figures" in md and "preset ablation_cpu (test preset)" in md
    assert "LiDAR strength 1.0" in md and "seeds 0, 1" in md


def test_all_seeds_failed_shows_failed_not_blank(tmp_path):
    jobs = [_job("M8P4", "0", "x0"), _job("M8P4", "1", "x1")]
    for job in jobs:
        write_failed_job(tmp_path, job)
    (row,) = build_table(SPEC, collect(jobs, tmp_path), tmp_path).rows
    assert row.state == "failed"
    assert "| failed | 72.03 |" in to_markdown(build_table(SPEC, collect(jobs, tmp_path)))


def test_incomplete_job_is_marked(tmp_path):
    job = _job("M8P4", "0", "y0")
    (tmp_path / "jobs" / "y0" / "checkpoints").mkdir(parents=True)
    (row,) = build_table(SPEC, collect([job], tmp_path), tmp_path).rows
    assert row.state == "incomplete" and "interrupted or running" in row.status_text()


def test_unreadable_metrics_count_as_failed(tmp_path):
    job = _job("M8P4", "0", "z0")
    (tmp_path / "jobs" / "z0" / "test").mkdir(parents=True)
    (tmp_path / "jobs" / "z0" / "test" / "metrics.json").write_text("{not json")
    (row,) = build_table(SPEC, collect([job], tmp_path), tmp_path).rows
    assert row.state == "failed" and "unreadable" in row.status_text()


def test_csv_and_latex(gff_outputs):
    root, jobs = gff_outputs
    table = build_table(SPEC, collect(jobs, root), root)
    rows = list(csv.DictReader(io.StringIO(to_csv(table))))
    assert [r["state"] for r in rows] == ["done", "partial", "missing"]
    assert float(rows[0]["add_auc_mean"]) == pytest.approx(62.0)
    assert float(rows[0]["add_auc_std"]) == pytest.approx(2.828427, rel=1e-5)
    assert float(rows[0]["add_auc_published"]) == 72.03
    assert rows[2]["add_auc_mean"] == "" and rows[2]["add_auc_published"] == ""
    tex = to_latex(table)
    assert r"\begin{tabular}" in tex and r"62.00 $\pm$ 2.83" in tex and r"\toprule" in tex
    assert "PUBLISHED" in tex and r"ablation\_cpu" in tex  # escaped for LaTeX


def test_swept_values_become_columns_and_rows(tmp_path):
    spec = SweepSpec("robustness_noise", "noise", (RowSpec("M8P4"),), published_table=None)
    jobs = []
    for strength, add in (("0.03", 80.0), ("1.0", 50.0)):
        for seed in ("0", "1"):
            job = Job("robustness_noise", "M8P4", (("data.synthetic.lidar.strength", strength),),
                      seed, (), f"s{strength}-{seed}")  # fmt: skip
            write_done_job(
                tmp_path, job, block(add + int(seed), 90.0, 5.0, 40.0), strength=float(strength)
            )
            jobs.append(job)
    table = build_table(spec, collect(jobs, tmp_path), tmp_path)
    assert table.param_keys == ("data.synthetic.lidar.strength",)
    assert [dict(r.params)["data.synthetic.lidar.strength"] for r in table.rows] == ["0.03", "1.0"]
    md = to_markdown(table)
    assert (
        "| variant | strength | ADD AUC | ADD-S AUC |" in md
        and "(published)" not in md.splitlines()[2]
    )
    assert "80.50 ± 0.71" in md and "publishes no table" in md


def test_per_object_table_orders_objects_and_marks_published(gff_outputs):
    root, jobs = gff_outputs
    per_object = {"black_expo_marker": block(10.0, 20.0, 0, 0, depth_add=0.5),
                  "mac_cheese_modified": block(50.0, 70.0, 0, 0, depth_add=0.1)}  # fmt: skip
    extra = _job("M8P4", "2", "a2")
    write_done_job(root, extra, block(62.0, 82.0, 12.0, 52.0), per_object=per_object)
    t = build_per_object_table(build_table(SPEC, collect([*jobs, extra], root), root))
    assert len(t.objects) == 18 + 2  # every DTTD-Mobile object, then the two summary rows
    assert t.objects[0] == "mac_cheese_modified" and t.objects[9] == "black_expo_marker"
    assert t.objects[-2:] == ["all (pooled)", "mean of objects"]
    md = per_object_markdown(t)
    marker = next(line for line in md.splitlines() if line.startswith("| black_expo_marker |"))
    assert marker.startswith("| black_expo_marker | 0.5000 | 10.00 | 20.00 |")
    assert "| missing | missing |" in marker  # the never-run variant
    assert "73.99" in md and "(published)" in md
    pear = next(line for line in md.splitlines() if line.startswith("| pear |"))
    assert pear.startswith("| pear | n/a | no instances | no instances |")


def test_write_table_files(gff_outputs, tmp_path):
    root, jobs = gff_outputs
    paths = write_table_files(build_table(SPEC, collect(jobs, root), root), tmp_path / "out")
    assert sorted(p.name for p in paths) == sorted(
        ["ablation_gff.md", "ablation_gff.tex", "ablation_gff.csv", "ablation_gff_per_object.md",
         "ablation_gff_per_object.tex", "ablation_gff_per_object.csv"])  # fmt: skip


def test_ycb_video_jobs_get_the_ycb_style_table(tmp_path):
    spec = SweepSpec("comparison", "DTTDNet vs DenseFusion", (RowSpec("DTTDNet"), RowSpec("DF")),
                     published_table=None)  # fmt: skip
    objects = {"002_master_chef_can": block(50.0, 90.0, 0, 0), "024_bowl": block(40.0, 80.0, 0, 0)}
    jobs = [Job("comparison", row, (), seed, (), f"{row}{seed}")
            for row in ("DTTDNet", "DF") for seed in ("0", "1")]  # fmt: skip
    for i, job in enumerate(jobs):
        figures = block(60.0, 85.0 + i, 10.0, 70.0 + i)
        write_done_job(tmp_path, job, figures, per_object=objects, source="ycb_video")
    paths = write_table_files(build_table(spec, collect(jobs, tmp_path), tmp_path), tmp_path / "o")
    names = {p.name for p in paths}
    assert {"comparison_ycb_video.md", "comparison_ycb_video.csv"} <= names
    md = (tmp_path / "o" / "comparison_ycb_video.md").read_text()
    assert "| DTTDNet: ADD-S AUC | DTTDNet: ADD-S < 2 cm (%) | DF: ADD-S AUC |" in md
    assert "| 024_bowl | 80.00 ± 0.00 | 0.00 ± 0.00 |" in md
    # pooled: ADD-S AUC 85, 86 for DTTDNet's seeds, ADD-S < 2 cm (the block's 1 cm figure) 70, 71
    assert "| all (pooled) | 85.50 ± 0.71 | 70.50 ± 0.71 | 87.50 ± 0.71 | 72.50 ± 0.71 |" in md
    assert "| DTTDNet (published) | 94.19 | 96.14 |" in md
    assert "| DenseFusion (published) | 91.20 | 95.30 |" in md
    # Jobs on other data get no such table.
    other = tmp_path / "synthetic"
    for job in jobs:
        write_done_job(other, job, block(60.0, 85.0, 10.0, 70.0))
    paths = write_table_files(build_table(spec, collect(jobs, other), other), other / "o")
    assert not any("ycb" in p.name for p in paths)


def test_published_rows_are_the_papers():
    assert published_row("cdl", "M8P4+GFF, CDL on CAD model")["add_auc"] == 73.99
    assert published_row("fusion", "m8p4") == PUBLISHED["gff"]["M8P4"]
    assert published_row(None, "x") is None
    with pytest.raises(KeyError, match="no published row"):
        published_row("gff", "M8P4+GFF")


def test_baseline_row_per_swept_value_from_the_jobs_test_splits(tmp_path):
    spec = SweepSpec("robustness_noise", "noise", (RowSpec("M8P4"),), published_table=None)
    jobs = []
    for strength, base in (("0.03", 30.0), ("1.0", 12.0)):
        for seed in ("0", "1"):
            job = Job("robustness_noise", "M8P4", (("data.synthetic.lidar.strength", strength),),
                      seed, (), f"s{strength}-{seed}")  # fmt: skip
            write_done_job(tmp_path, job, block(50.0, 90.0, 5.0, 40.0), strength=float(strength),
                           baseline=block(base, 40.0, 0.0, 1.0))  # fmt: skip
            jobs.append(job)
    failed = Job("robustness_noise", "M8P4", (("data.synthetic.lidar.strength", "2.0"),), "0",
                 (), "s2-0")  # fmt: skip
    write_failed_job(tmp_path, failed)
    table = build_table(spec, collect([*jobs, failed], tmp_path), tmp_path)
    baselines = [r for r in table.rows if r.is_baseline]
    # One per swept value that has a finished job (a failed group has no baseline to show).
    assert [dict(r.params)["data.synthetic.lidar.strength"] for r in baselines] == ["0.03", "1.0"]
    assert baselines[0].stat("add_auc") == (30.0, 0.0) and baselines[1].stat("add_auc")[0] == 12.0
    md = to_markdown(table)
    assert "| baseline: centroid + identity R | 1.0 | 12.00 ± 0.00 |" in md
    assert "no training" in md
    # Per-object tables and per-instance figures come from the variants' own files only.
    from dttd.reports.tables import build_per_object_table

    variants = build_per_object_table(table).variants
    assert len(variants) == 3 and not any(r.is_baseline for r in variants)  # incl. the failed one
    assert len(table.rows) == 5


def test_paper_objects_are_the_generators_objects():
    """The per-object table's row order comes from the paper's object list; the generator draws
    the same 18 objects (names and release ids), so synthetic runs fill the paper's rows."""
    from dttd.data.synthetic.objects import OBJECTS
    from dttd.reports.published import DTTD_MOBILE_OBJECTS

    assert {spec.id: spec.name for spec in OBJECTS.values()} == DTTD_MOBILE_OBJECTS


# --------------------------------------------------------------------------------------------
# Intervals and the paper's claims
# --------------------------------------------------------------------------------------------
def _instances(seed: int, factor: float = 1.0, n: int = 120) -> list[tuple[float, float, float]]:
    import numpy as np

    rng = np.random.default_rng(seed)
    add = rng.exponential(0.03, n) * factor
    return [(float(a), float(a) / 2, 0.2) for a in add]


def _claim_spec(claims, rows=("M8P4", "M8P4 + GFF")):
    from dttd.reports.sweep import ClaimSpec

    return SweepSpec(
        name="ablation_gff",
        title="GFF ablation",
        rows=tuple(RowSpec(r, (), r) for r in rows),
        published_table="gff",
        claims=tuple(ClaimSpec(*c) for c in claims),
    )


def test_cells_show_the_runs_figure_with_its_bootstrap_interval(tmp_path):
    jobs = [_job("M8P4", str(s), f"a{s}") for s in range(3)]
    for s, job in enumerate(jobs):
        write_done_job(tmp_path, job, block(60.0 + s, 80.0, 10.0, 50.0), instances=_instances(s))
    table = build_table(SPEC, collect(jobs, tmp_path))
    row = next(r for r in table.rows if r.label == "M8P4")
    interval = row.interval("add_auc")
    assert interval is not None and interval.seeds == 3 and interval.instances == 120
    md = to_markdown(table)
    assert f"61.00 [{interval.lo:.2f}, {interval.hi:.2f}]" in md
    assert "bootstrap over seeds and test instances" in md
    lines = list(csv.DictReader(io.StringIO(to_csv(table))))
    m8p4 = next(line for line in lines if line["variant"] == "M8P4")
    assert float(m8p4["add_auc_ci_lo"]) == pytest.approx(interval.lo, rel=1e-5)
    assert m8p4["mssd_ar_ci_lo"] == ""  # no per-instance figure: mean ± std only


def test_claims_are_paired_differences_with_the_papers_difference_beside(tmp_path):
    from dttd.reports.tables import build_claims, claims_csv, claims_markdown

    jobs = []
    for s in range(3):
        base, gff = _job("M8P4", str(s), f"a{s}"), _job("M8P4 + GFF", str(s), f"b{s}")
        write_done_job(tmp_path, base, block(60.0, 80.0, 10.0, 50.0), instances=_instances(s))
        write_done_job(
            tmp_path, gff, block(62.0, 81.0, 11.0, 51.0), instances=_instances(s, factor=0.9)
        )
        jobs += [base, gff]
    spec = _claim_spec([("GFF helps", "M8P4 + GFF", "M8P4"), ("GFF hurts", "M8P4", "M8P4 + GFF")])
    claims = build_claims(spec, build_table(spec, collect(jobs, tmp_path)))
    helps = [c for c in claims if c.claim.claim == "GFF helps"]
    assert [c.key for c in helps] == ["add_auc", "adds_auc", "rot_err_sym_median", "mssd_ar"]
    assert helps[0].reading == "reproduced" and helps[0].measured.seeds == 3
    # these jobs wrote no rotation errors or diameters per instance: said, not measured
    assert helps[2].measured is None and helps[3].measured is None
    assert helps[2].reading == "no per-instance rot_err_sym_deg in this job's outputs (job b0)"
    assert helps[0].published == pytest.approx(73.31 - 72.03)
    hurts = next(c for c in claims if c.claim.claim == "GFF hurts")
    assert hurts.reading == "not reproduced (reversed)"
    md = claims_markdown("claims", claims)
    assert "+1.28" in md and "reproduced" in md and "paired" in md
    assert "ablation_gff" in claims_csv(claims, "ablation_gff")


def test_claims_without_both_rows_say_why_and_growth_reads_the_swept_extremes(tmp_path):
    from dttd.reports.sweep import ClaimSpec
    from dttd.reports.tables import build_claims

    key = "data.synthetic.lidar.strength"
    spec = SweepSpec(
        name="noise", title="noise", rows=(RowSpec("A"), RowSpec("B"), RowSpec("C")),
        claims=(ClaimSpec("A beats B, more with noise", "A", "B", key), ClaimSpec("A beats C", "A", "C")),
    )  # fmt: skip
    jobs = []
    for strength, factor in (("0.03", 0.99), ("1.0", 0.95), ("2.0", 0.7)):
        for s in range(3):
            a = Job("noise", "A", ((key, strength),), str(s), (), f"a{strength}{s}")
            b = Job("noise", "B", ((key, strength),), str(s), (), f"b{strength}{s}")
            inst = _instances(s + 10 * len(strength))
            write_done_job(tmp_path, b, block(50, 80, 1, 1), instances=inst)
            write_done_job(
                tmp_path, a, block(50, 80, 1, 1), instances=[(x * factor, y, z) for x, y, z in inst]
            )
            jobs += [a, b]  # fmt: skip
    claims = build_claims(spec, build_table(spec, collect(jobs, tmp_path)))
    growth = [c for c in claims if " vs " in c.where]
    assert [c.where for c in growth] == ["strength 2.0 vs 0.03"] * 4
    assert growth[0].reading == "reproduced" and growth[0].published is None
    assert growth[3].reading.startswith("no per-instance mssd and diameter in this job's outputs")
    missing = [c for c in claims if c.claim.than == "C"]
    assert missing and all(c.measured is None for c in missing)
    assert all(c.reading == "row not in this sweep's results" for c in missing)


def test_sweep_files_name_claims_by_their_row_labels(tmp_path):
    from dttd.reports.sweep import load_sweep

    for name in ("ablation_gff", "ablation_cdl", "ablation_fusion", "comparison", "comparison_noise",
                 "robustness_noise"):  # fmt: skip
        assert load_sweep(name).claims, name
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: bad\nrows: [{label: A}, {label: B}]\nclaims: [{claim: x, better: A, than: Z}]\n"
    )
    with pytest.raises(ValueError, match="not a row label"):
        load_sweep(bad)
    bad.write_text(
        "name: bad\nrows: [{label: A}, {label: B}]\n"
        "claims: [{claim: x, better: A, than: B, grows_with: seed}]\n"
    )
    with pytest.raises(ValueError, match="not a swept key"):
        load_sweep(bad)
