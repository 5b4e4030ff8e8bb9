"""Tiny versions of the sweeps end to end: jobs run, are reused, and produce tables and figures."""

from __future__ import annotations

import csv
import json

import pytest

from dttd.reports.__main__ import main
from dttd.reports.tables import BASELINE_LABEL

from .conftest import run_reports

FIGURES = ("ablation_gff_accuracy_curves", "gff_token_histogram", "attention_maps")


def test_tiny_gff_sweep_writes_tables_and_figures(tiny_gff_sweep):
    root, reports, _, stdout = tiny_gff_sweep
    assert "2 distinct jobs" in stdout and "Estimate:" in stdout
    assert "[1/2] ablation_gff: M8P4 seed=0" in stdout and "left" in stdout
    for ext in ("md", "tex", "csv"):
        assert (reports / f"ablation_gff.{ext}").is_file()
        assert (reports / f"ablation_gff_per_object.{ext}").is_file()
    for name in FIGURES:
        for ext in ("png", "pdf"):
            assert (reports / "figures" / f"{name}.{ext}").stat().st_size > 1000, name
    rows = list(csv.DictReader(open(reports / "ablation_gff.csv")))
    assert [r["variant"] for r in rows] == ["M8P4", "M8P4 + GFF", BASELINE_LABEL]
    baseline, rows = rows[-1], rows[:-1]
    assert baseline["state"] == "done" and 0 <= float(baseline["add_auc_mean"]) <= 100
    assert all(r["state"] == "done" and 0 <= float(r["add_auc_mean"]) <= 100 for r in rows)
    assert [float(r["add_auc_published"]) for r in rows] == [72.03, 73.31]
    md = (reports / "ablation_gff.md").read_text()
    assert "preset tiny" in md and "(published)" in md
    for job in (root / "jobs").iterdir():
        record = json.loads((job / "job.json").read_text())
        assert record["status"] == "done" and (job / ".hydra" / "config.yaml").is_file()
        assert (job / "test" / "metrics.json").is_file()


def test_rerun_reuses_finished_jobs_and_tables_rebuild_without_training(
    tiny_gff_sweep, tmp_path, capsys
):
    root, _, data, _ = tiny_gff_sweep
    stamps = {p: p.stat().st_mtime for p in root.glob("jobs/*/test/metrics.json")}
    common = ["ablation_gff", "--scale", "tiny", "--root", str(root), "--no-figures"]
    assert main(["run", *common, "--set", "seed=0", "--reports", str(tmp_path / "r1"),
                 "--data-dir", str(data)]) == 0  # fmt: skip
    assert "2 finished, 0 to run" in capsys.readouterr().out
    assert {p: p.stat().st_mtime for p in root.glob("jobs/*/test/metrics.json")} == stamps
    # Two seeds asked for: seed 1 was never run and shows as a marked gap, seed 0 stays.
    assert main(["tables", *common, "--reports", str(tmp_path / "r2")]) == 0
    assert "2 rows (+ baseline), 2 incomplete" in capsys.readouterr().out
    md = (tmp_path / "r2" / "ablation_gff.md").read_text()
    assert md.count("1/3 seeds; seed=1: missing (not run); seed=2: missing (not run)") == 2


@pytest.mark.slow
def test_every_sweep_runs_at_tiny_scale_with_shared_jobs_run_once(tmp_path):
    """Every sweep, one seed, two noise strengths: 13 distinct jobs serve 21 table cells (the
    ablation tables' jobs are the noise sweeps' strength-1.0 jobs, the comparison tables'
    DTTDNet rows the GFF and robustness tables' M8P4 + GFF jobs, DenseFusion at equal time at
    strength 1.0 both comparisons' job)."""
    reports = tmp_path / "reports"
    proc = run_reports("run", "--scale", "tiny", "--set", "seed=0",
                       "--set", "data.synthetic.lidar.strength=0.1,1.0",
                       "--root", str(tmp_path / "sweeps"), "--reports", str(reports),
                       "--data-dir", str(tmp_path / "data"), "--threads", "1", timeout=1800)  # fmt: skip
    assert "13 distinct jobs (21 table cells; 4 jobs serve several tables)" in proc.stdout
    assert len(list((tmp_path / "sweeps" / "jobs").iterdir())) == 13
    for name in (
        "ablation_gff",
        "ablation_cdl",
        "ablation_fusion",
        "robustness_noise",
        "comparison",
    ):
        rows = list(csv.DictReader(open(reports / f"{name}.csv")))
        assert rows and all(r["state"] == "done" for r in rows), name
    for name in ("robustness_noise_shadow_add_vs_depth_add",
                 "robustness_noise_add_auc_vs_depth_add",
                 "comparison_noise_shadow_add_vs_depth_add",
                 "comparison_noise_add_auc_vs_depth_add",
                 "ablation_fusion_accuracy_curves", "ablation_cdl_accuracy_curves"):  # fmt: skip
        assert (reports / "figures" / f"{name}.png").is_file(), name
    assert not (reports / "robustness_noise_per_object.md").exists()


def test_the_runner_hands_every_pending_job_to_the_joblib_launcher_in_one_multirun(tmp_path):
    """Two tiny jobs (the GFF sweep, one seed) through Hydra's joblib launcher, 2 at a time, in
    one multirun: both results land in their job directories, and a rerun finds them done."""
    root, data = tmp_path / "sweeps", tmp_path / "data"
    common = ["ablation_gff", "--scale", "tiny", "--set", "seed=0", "--root", str(root),
              "--data-dir", str(data), "--no-figures"]  # fmt: skip
    proc = run_reports("run", *common, "--reports", str(tmp_path / "r1"), "--threads", "1",
                       "--launcher", "joblib", "--launcher-option", "hydra.launcher.n_jobs=2")  # fmt: skip
    assert "handing 2 jobs to the joblib launcher in one multirun" in proc.stdout
    # Their shared dataset is generated once, before the two jobs start side by side.
    assert proc.stdout.count(f"generating {data}") == 1
    (launch,) = root.glob("launches/*.json")
    assert len(json.loads(launch.read_text())) == 2
    log = launch.with_suffix(".log").read_text()
    assert "Joblib.Parallel(n_jobs=2" in log  # one multirun, both jobs in one parallel batch
    jobs = sorted((root / "jobs").glob("*/job.json"))
    assert len(jobs) == 2
    for record_path in jobs:
        record = json.loads(record_path.read_text())
        assert record["status"] == "done" and record["launcher"] == "joblib"
        assert (record_path.parent / "test" / "metrics.json").is_file()
    rerun = run_reports("run", *common, "--reports", str(tmp_path / "r2"), "--launcher", "joblib")
    assert "2 finished, 0 to run" in rerun.stdout and "handing" not in rerun.stdout
    rows = list(csv.DictReader(open(tmp_path / "r2" / "ablation_gff.csv")))
    assert [(r["variant"], r["state"]) for r in rows[:2]] == [
        ("M8P4", "done"),
        ("M8P4 + GFF", "done"),
    ]
