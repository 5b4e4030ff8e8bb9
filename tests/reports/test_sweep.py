"""Sweep files, their expansion into jobs, job keys (deduplication), the runner's bookkeeping."""

from __future__ import annotations

import json
import os
import shlex
import socket
import sys

import pytest

from dttd.reports.published import published_row
from dttd.reports.sweep import (
    SWEEPS_DIR,
    Job,
    KeyCache,
    RunOptions,
    assign_keys,
    batch_command,
    expand,
    job_overrides,
    job_status,
    launch_command,
    load_sweep,
    multirun_commands,
    plan_run,
    replace_overrides,
    run_job,
)
from dttd.reports.tables import build_table, collect

from .fake_jobs import block, write_done_job

SWEEPS = ("ablation_gff", "ablation_cdl", "ablation_fusion", "robustness_noise")


@pytest.mark.parametrize("name", SWEEPS)
def test_every_sweep_file_parses_with_three_seeds_and_known_published_rows(name):
    spec = load_sweep(name)
    assert spec.name == name and spec.path == SWEEPS_DIR / f"{name}.yaml"
    jobs = expand(spec, "cpu")
    seeds = {j.seed for j in jobs}
    assert len(seeds) >= 3  # what a paired difference with an interval needs at the least
    assert {j.seed for j in expand(spec, "smoke")} == {"0"}  # the smoke scale: one seed
    assert {j.row for j in jobs} == {r.label for r in spec.rows}
    for row in spec.rows:
        if row.published is not None:
            assert published_row(spec.published_table, row.published)  # no typo in the file
    assert all(j.overrides[0] == "experiment=ablation_cpu" for j in jobs)


def test_sweeps_cover_the_spec():
    fusion = {r.label for r in load_sweep("ablation_fusion").rows}
    assert fusion == {"m2p1", "m2p2", "m2p4", "m4p2", "m8p4"}
    cdl = [r.overrides for r in load_sweep("ablation_cdl").rows]
    assert {o for ov in cdl for o in ov} == {"cdl=depth", "cdl=cad", "cdl=none"}
    robustness = expand(load_sweep("robustness_noise"), "cpu")
    strengths = {float(dict(j.params)["data.synthetic.lidar.strength"]) for j in robustness}
    # 5 levels, depth-ADD ~0.01 m .. ~0.4 m on the DTTD-like tables, the DTTD-like level among them
    assert len(strengths) >= 5 and min(strengths) <= 0.03 and max(strengths) >= 2.0
    assert 1.0 in strengths
    assert all("data=synthetic_tabletop_dttd" in j.overrides for j in robustness)
    assert {j.row for j in robustness} == {"M8P4 + GFF", "M8P4"}
    comparison = expand(load_sweep("comparison"), "cpu")
    models = {"DTTDNet (M8P4 + GFF)", "DenseFusion", "DenseFusion (equal time)"}
    assert {j.row for j in comparison} == models
    # The equal-time row trains longer than the same-steps row, only where the ratio was measured
    epochs = {j.row: [o for o in j.overrides if o.startswith("trainer.max_epochs=")][-1:]
              for j in comparison}  # fmt: skip
    assert epochs["DenseFusion"] == [] and epochs["DenseFusion (equal time)"] == [
        "trainer.max_epochs=6"
    ]
    assert {j.row for j in expand(load_sweep("comparison"), "paper")} == models - {
        "DenseFusion (equal time)"
    }
    noisy = expand(load_sweep("comparison_noise"), "cpu")
    assert {j.row for j in noisy} == models - {"DenseFusion"}  # equal time at the CPU scales
    noisy_paper = expand(load_sweep("comparison_noise"), "paper")  # the paper's 100 epochs
    assert {j.row for j in noisy_paper} == models - {"DenseFusion (equal time)"}
    assert {dict(j.params)["data.synthetic.lidar.strength"] for j in noisy} == {
        dict(j.params)["data.synthetic.lidar.strength"] for j in robustness
    }


def test_expansion_order_params_and_replace():
    spec = load_sweep("robustness_noise")
    jobs = expand(spec, "tiny", replace=["seed=0", "data.synthetic.lidar.strength=0.1,1.0"])
    assert len(jobs) == 2 * 2
    first = jobs[0]
    assert first.row == "M8P4 + GFF" and first.seed == "0"
    assert first.params == (("data.synthetic.lidar.strength", "0.1"),)
    assert "+gff=true" in first.overrides and "seed=0" in first.overrides


def test_job_overrides_never_repeat_a_key_and_sweep_files_win():
    spec = load_sweep("robustness_noise")
    overrides = job_overrides(
        spec, spec.rows[0], "paper", extra=["data.root=/real", "trainer.devices=4"]
    )
    keys = [o.split("=", 1)[0].lstrip("+") for o in overrides]
    assert len(keys) == len(set(keys))
    assert "data.root=null" in overrides and "trainer.devices=4" in overrides
    assert replace_overrides(["a=1", "b=2"], ["b=3", "c=4"]) == ["a=1", "b=3", "c=4"]


def test_multirun_commands_expand_to_the_same_jobs():
    spec = load_sweep("ablation_cdl")
    (command,) = multirun_commands(spec, "cpu")[:1]
    args = shlex.split(command)
    assert args[:3] == ["python", "src/train.py", "-m"]
    assert "seed=0,1,2" in args and "cdl=depth" in args


def test_job_keys_follow_the_composed_config(tmp_path):
    def job(*overrides):
        return Job("t", "r", (), None, ("experiment=tiny", *overrides))

    jobs = [job(), job("+gff=false"), job("data.synthetic.lidar.strength=1.0"), job("+gff=true"),
            job("++gff=true"), job("cdl=none"), job("logger=csv", "extras.print_config=true"),
            job("seed=1")]  # fmt: skip
    keyed, datasets = assign_keys(jobs, KeyCache(tmp_path))
    k = [j.key for j in keyed]
    assert k[0] == k[1] == k[2] == k[6]  # defaults written out, or result-neutral settings
    assert k[3] == k[4] != k[0]  # GFF on, however appended
    assert len({k[0], k[3], k[5], k[7]}) == 4
    assert len(set(datasets.values())) == 1  # one tiny dataset for all of them
    cache = json.loads((tmp_path / "job_keys.json").read_text())
    assert len(cache["entries"]) == len(jobs)
    again, _ = assign_keys(jobs, KeyCache(tmp_path))  # from the cache: no compose
    assert [j.key for j in again] == k


def test_plan_skips_finished_jobs_and_counts_shared_ones(tmp_path):
    jobs = [Job("a", "r", (), "0", ("x=1",), "k1"), Job("b", "r", (), "0", ("x=1",), "k1"),
            Job("a", "s", (), "0", ("x=2",), "k2")]  # fmt: skip
    write_done_job(tmp_path, jobs[0], block(1, 2, 3, 4))
    plan = plan_run(jobs, {"k1": None, "k2": "synthetic-abc"}, tmp_path, "cpu", tmp_path / "data")
    assert [j.key for j in plan.jobs] == ["k1", "k2"]
    assert [j.key for j in plan.todo] == ["k2"]
    assert plan.shared["k1"] == ["a: r", "b: r"]
    assert plan.datasets_to_generate == ["synthetic-abc"]
    assert plan.seconds_per_job == 42.0  # the finished job's recorded time
    assert plan.estimate_seconds == pytest.approx(42.0 + plan.seconds_per_dataset)


def test_the_estimate_times_a_job_by_the_finished_jobs_of_its_row(tmp_path):
    long, short = (Job("a", row, (), seed, (f"x={row}", f"seed={seed}"), f"{row}{seed}")
                   for row in ("long", "short") for seed in "0")  # fmt: skip
    for job, seconds in ((long, 100.0), (short, 10.0)):
        write_done_job(tmp_path, job, block(1, 2, 3, 4))
        record = tmp_path / "jobs" / job.key / "job.json"
        record.write_text(json.dumps({"key": job.key, "status": "done", "seconds": seconds}))
    todo = [Job("a", row, (), "1", (f"x={row}", "seed=1"), f"{row}1") for row in ("long", "short")]
    todo.append(Job("a", "new", (), "1", ("x=new", "seed=1"), "new1"))  # no finished job: median
    plan = plan_run([long, short, *todo], {}, tmp_path, "cpu", tmp_path, workers=2)
    assert plan.seconds_per_job == 55.0 and plan.done_seconds == [100.0, 10.0]
    assert plan.estimate_seconds == pytest.approx(100.0)  # the long job bounds (100+10+55)/2
    assert plan.from_nothing_seconds == pytest.approx((110 + 165) / 2)


def test_a_job_with_a_time_budget_is_estimated_at_its_budget(tmp_path):
    """A main job (cosine over its 13 minutes) trains until the time is up, whatever the
    sweep preset's usual job takes; a job that ends by its steps keeps that usual time."""
    from dttd.reports.plan import BUDGETED_JOB_EXTRA_SECONDS

    budgeted = Job("a", "main", (), "0", ("x=1",), "k1", budget_s=780.0)
    plain = Job("a", "sweep", (), "0", ("x=2",), "k2")
    plan = plan_run([budgeted, plain], {}, tmp_path, "cpu", tmp_path, workers=1)
    assert plan.estimate_seconds == pytest.approx(
        780.0 + BUDGETED_JOB_EXTRA_SECONDS + plan.seconds_per_job
    )
    [keyed] = assign_keys([Job("rotation_recipe", "recipe", (), None, ("experiment=cpu",))],
                          KeyCache(None))[0]  # fmt: skip
    assert keyed.budget_s == 13 * 60.0  # conf/experiment/cpu.yaml: 13 minutes, cosine over them
    [steps] = assign_keys([Job("s", "r", (), None, ("experiment=ablation_cpu",))], KeyCache(None))[
        0
    ]
    assert steps.budget_s is None  # a fixed step schedule: max_time is only a safety net


def test_a_job_another_live_runner_holds_is_not_planned(tmp_path):

    job = Job("a", "r", (), "0", ("x=1",), "k1")
    (tmp_path / "jobs" / "k1").mkdir(parents=True)
    record = {"status": "running", "runner_pid": os.getppid(), "host": socket.gethostname()}
    (tmp_path / "jobs" / "k1" / "job.json").write_text(json.dumps(record))
    assert plan_run([job], {}, tmp_path, "cpu", tmp_path).todo == []
    record["runner_pid"] = 2**22 + 12345  # no such process: an interrupted run, to resume
    (tmp_path / "jobs" / "k1" / "job.json").write_text(json.dumps(record))
    assert plan_run([job], {}, tmp_path, "cpu", tmp_path).todo == [job]


def test_launch_command_resumes_and_the_batch_command_hands_a_job_list_to_a_launcher(tmp_path):
    job = Job("a", "r", (), "0", ("experiment=tiny", "seed=0"), "k")
    command = launch_command(job, tmp_path)
    assert command[-1] == f"hydra.run.dir={tmp_path}" and "-m" not in command
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert f"ckpt_path={tmp_path / 'checkpoints' / 'last.ckpt'}" in launch_command(job, tmp_path)
    options = RunOptions(launcher="slurm_gpu", launcher_options=("hydra.launcher.partition=gpu",))
    command = batch_command(tmp_path / "list.json", tmp_path / "jobs", options)
    assert command[2:] == [
        "-m", "hydra/sweeper=job_list", f"hydra.sweeper.jobs_file={tmp_path / 'list.json'}",
        "hydra/launcher=slurm_gpu", f"hydra.sweep.dir={tmp_path / 'jobs'}",
        "hydra.launcher.partition=gpu",
    ]  # fmt: skip


def test_job_list_sweeper_rejects_a_bad_list_naming_the_file(tmp_path):
    from hydra_plugins.dttd_job_list_sweeper.job_list_sweeper import read_jobs_file

    path = tmp_path / "list.json"
    for text, problem in (("[", "cannot read"), ("[]", "non-empty"), ('[{"subdir": "k"}]', "overrides"),
                          ('[{"overrides": []}]', "subdir")):  # fmt: skip
        path.write_text(text)
        with pytest.raises(ValueError, match=problem) as err:
            read_jobs_file(path)
        assert str(path) in str(err.value)


def test_a_failing_job_is_recorded_and_tabled_as_failed(tmp_path):
    job = Job(
        "ablation_gff", "M8P4", (), "0", ("experiment=tiny", "model.modality_layers=abc"), "bad"
    )
    status = run_job(job, tmp_path, RunOptions(timeout=120))
    assert status.state == "failed" and "runner.log" in status.detail
    record = json.loads((tmp_path / "jobs" / "bad" / "job.json").read_text())
    assert record["status"] == "failed" and record["returncode"] != 0
    assert "modality_layers" in (tmp_path / "jobs" / "bad" / "runner.log").read_text()
    assert job_status(tmp_path / "jobs" / "bad").state == "failed"
    table = build_table(load_sweep("ablation_gff"), collect([job], tmp_path), tmp_path)
    assert table.rows[0].state == "failed"


def test_a_job_failing_in_a_launcher_batch_is_recorded_and_the_others_still_run(tmp_path):
    from dttd.reports.sweep import Plan, launch_batch

    missing = tmp_path / "no_such_dataset"
    bad = Job(
        "t", "bad", (), "0", ("experiment=tiny", "data=dttd_mobile", f"data.root={missing}"), "bad"
    )
    good = Job("t", "good", (), "0", ("experiment=tiny", "trainer.max_epochs=1"), "good")
    plan = Plan([bad, good], [bad, good], [], [], [], 1.0, 1.0)
    runtime = (*RunOptions().runtime, f"paths.data_dir={tmp_path / 'data'}")
    lines: list[str] = []
    options = RunOptions(runtime=runtime, launcher="basic", timeout=300, threads=1)
    results = launch_batch(plan, tmp_path, options, lines.append)
    assert results["bad"].state == "failed" and results["good"].state == "done"
    record = json.loads((tmp_path / "jobs" / "bad" / "job.json").read_text())
    assert record["status"] == "failed" and record["launcher"] == "basic"
    error = tmp_path / "jobs" / "bad" / "launch_error.txt"
    assert "DTTDDataModule" in error.read_text() and any(str(error) in line for line in lines)


def test_a_runner_skips_a_job_another_runner_took_after_the_plan_was_made(tmp_path):
    from dttd.reports.sweep import run_jobs

    job = Job("a", "r", (), "0", ("experiment=tiny", "seed=0"), "k1")
    plan = plan_run([job], {}, tmp_path, "tiny", tmp_path)
    assert plan.todo == [job]
    # A second runner (alive, this host) starts the job before this one reaches it.
    record = {"status": "running", "runner_pid": os.getppid(), "host": socket.gethostname()}
    (tmp_path / "jobs" / "k1").mkdir(parents=True)
    (tmp_path / "jobs" / "k1" / "job.json").write_text(json.dumps(record))
    lines: list[str] = []
    assert run_jobs(plan, tmp_path, RunOptions(timeout=5), lines.append) == {}
    assert lines == ["[1/1] a: r seed=0: taken by another runner, skipped"]
    assert json.loads((tmp_path / "jobs" / "k1" / "job.json").read_text()) == record


_FAKE_TRAIN = """
import json, os, sys, time
from pathlib import Path
d = Path(sys.argv[1])
(d / "test").mkdir(parents=True, exist_ok=True)
start = time.time()
time.sleep(float(sys.argv[2]))
(d / "span.json").write_text(json.dumps([start, time.time(), os.environ.get("OMP_NUM_THREADS")]))
(d / "gpu.txt").write_text(os.environ.get("CUDA_VISIBLE_DEVICES", "<unset>"))
(d / "test" / "metrics.json").write_text(json.dumps({"all": {}}))
"""


def test_each_local_worker_runs_its_jobs_on_its_own_gpu(tmp_path, monkeypatch):
    """Four jobs, two workers, ``--gpus 3,5``: every job sees exactly one of the two GPUs, both
    are used, the two jobs that run at once see different ones, and each job's record says
    which it had."""
    from dttd.reports import sweep

    script = tmp_path / "fake_train.py"
    script.write_text(_FAKE_TRAIN)
    monkeypatch.setattr(sweep, "launch_command",
                        lambda job, d, runtime: [sys.executable, str(script), str(d), "0.8"])  # fmt: skip
    monkeypatch.setattr(sweep, "usable_cores", lambda: 4)
    monkeypatch.setattr(sweep, "generate_missing_datasets", lambda jobs, data_dir, echo: [])
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1,2,3,4,5")
    jobs = [Job("a", f"r{i}", (), "0", (f"x={i}",), f"k{i}") for i in range(4)]
    plan = plan_run(jobs, {}, tmp_path, "cpu", tmp_path, workers=2)
    lines: list[str] = []
    options = RunOptions(workers=2, timeout=60, gpus=sweep.parse_gpus("3,5"))
    results = sweep.run_jobs(plan, tmp_path, options, lines.append)
    assert all(status.state == "done" for status in results.values())
    seen = {k: (tmp_path / "jobs" / k / "gpu.txt").read_text() for k in results}
    assert set(seen.values()) == {"3", "5"}
    spans = {k: json.loads((tmp_path / "jobs" / k / "span.json").read_text()) for k in results}
    for a in results:
        for b in results:
            overlap = max(spans[a][0], spans[b][0]) < min(spans[a][1], spans[b][1])
            if a < b and overlap:
                assert seen[a] != seen[b], (a, b)  # jobs side by side never share a GPU
    records = {k: json.loads((tmp_path / "jobs" / k / "job.json").read_text()) for k in results}
    assert {k: r["gpu"] for k, r in records.items()} == seen
    assert "worker 0 -> CUDA_VISIBLE_DEVICES=3, worker 1 -> CUDA_VISIBLE_DEVICES=5" in lines[0]


def test_gpu_lists_are_checked_and_visible_gpus_follow_the_environment(monkeypatch):
    from dttd.reports.sweep import parse_gpus, visible_gpus

    assert parse_gpus("0, 2") == ("0", "2")
    for bad in ("", "0,0", "a", "0,-1"):
        with pytest.raises(ValueError, match="--gpus"):
            parse_gpus(bad)
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4,7")
    assert visible_gpus() == ("4", "7")
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    assert visible_gpus() == ()


def test_local_workers_run_jobs_at_once_with_a_share_of_the_cores_each(tmp_path, monkeypatch):
    """Three jobs, two workers: two run side by side (their spans overlap), the third after one
    of them; each gets cores // workers threads; every job is recorded as done."""
    from dttd.reports import sweep

    script = tmp_path / "fake_train.py"
    script.write_text(_FAKE_TRAIN)
    monkeypatch.setattr(sweep, "launch_command",
                        lambda job, d, runtime: [sys.executable, str(script), str(d), "1.5"])  # fmt: skip
    monkeypatch.setattr(sweep, "usable_cores", lambda: 4)
    monkeypatch.setattr(sweep, "generate_missing_datasets", lambda jobs, data_dir, echo: [])
    jobs = [Job("a", f"r{i}", (), "0", (f"x={i}",), f"k{i}") for i in range(3)]
    plan = plan_run(jobs, {}, tmp_path, "cpu", tmp_path, workers=2)
    assert plan.estimate_seconds == pytest.approx(1.5 * plan.seconds_per_job)  # 3 jobs, 2 at once
    lines: list[str] = []
    results = sweep.run_jobs(plan, tmp_path, RunOptions(workers=2, timeout=60), lines.append)
    assert sorted(results) == ["k0", "k1", "k2"]
    assert all(status.state == "done" for status in results.values())
    spans = {k: json.loads((tmp_path / "jobs" / k / "span.json").read_text()) for k in results}
    assert {threads for _, _, threads in spans.values()} == {"2"}
    (s0, e0, _), (s1, e1, _), (s2, _, _) = (spans[k] for k in ("k0", "k1", "k2"))
    assert max(s0, s1) < min(e0, e1)  # the first two overlap
    assert s2 >= min(e0, e1) - 0.05  # the third waits for a free worker
    assert lines[0] == "running 3 jobs, 2 at a time, 2 thread(s) each"
    assert sum(line.startswith("[") for line in lines) == 3


def test_a_row_defined_at_some_scales_only_drops_out_with_its_claims_elsewhere(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "name: s\nrows:\n  - {label: a}\n  - {label: b, at_scale: {cpu: [x=2]}}\n"
        "claims:\n  - {claim: b beats a, better: b, than: a}\n"
    )
    spec = load_sweep(path)
    assert [r.overrides for r in spec.at("cpu").rows] == [(), ("x=2",)]
    assert len(spec.at("cpu").claims) == 1
    assert [r.label for r in spec.at("paper").rows] == ["a"] and spec.at("paper").claims == ()
    assert [j.row for j in expand(spec, "paper")] == ["a"]
    path.write_text("name: s\nrows:\n  - {label: b, at_scale: {gpu: [x=2]}}\n")
    with pytest.raises(ValueError, match="unknown scales"):
        load_sweep(path)
    path.write_text("name: s\nrows:\n  - {label: b, overide: [x=2]}\n")
    with pytest.raises(ValueError, match="unknown keys"):
        load_sweep(path)


def test_workers_default_per_scale_capped_by_the_cores(monkeypatch):
    import argparse

    from dttd.reports import __main__ as cli

    def workers(cores, **kw):
        monkeypatch.setattr(cli, "usable_cores", lambda: cores)
        args = {"scale": "cpu", "workers": None, "launcher": None, **kw}
        return cli._workers(argparse.Namespace(**args))

    assert workers(2) == 2 and workers(1) == 1 and workers(8, scale="paper") == 1
    assert workers(8, workers=3) == 3 and workers(2, workers=3) == 2
    assert workers(8, launcher="joblib") == 1  # a launcher runs the jobs its own way
    with pytest.raises(SystemExit, match="at least 1"):
        workers(2, workers=0)


def test_a_launcher_whose_plugin_is_missing_is_refused_naming_the_extra(monkeypatch):
    import importlib.util

    from dttd.reports.sweep import check_launcher_installed

    check_launcher_installed("joblib")  # installed with the dev extras
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if "submitit" in name else real(name, *a))  # fmt: skip
    with pytest.raises(ValueError, match=r"slurm_gpu.*\.\[launchers\]"):
        check_launcher_installed("slurm_gpu")
    check_launcher_installed("joblib")
