"""Sweeps: one job that fails (bad config, exception, killed, corrupt output) leaves the other jobs
and the tables intact, and re-running the sweep finishes only what is missing.

The runner (``python -m dttd.reports run``) is the real one; the jobs it launches are a stand-in
for ``src/train.py`` (written to a temporary file) that writes a run's outputs in a fraction of a
second, or fails the way a real run does: an exception mid-training, a SIGKILL, a hang.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dttd.reports import sweep
from dttd.reports.__main__ import main
from dttd.reports.sweep import job_status

REPO = Path(__file__).resolve().parents[2]

FAKE_TRAIN = r"""
import json, os, signal, sys, time
from pathlib import Path

args = sys.argv[1:]
run = Path(next(a.split("=", 1)[1] for a in args if a.startswith("hydra.run.dir=")))
plan = json.loads(os.environ.get("FAKE_TRAIN_PLAN", "{}"))
behaviour = next((b for marker, b in plan.items() if marker in args), "ok")
run.mkdir(parents=True, exist_ok=True)
with open(run / "invocations.txt", "a") as f:
    f.write(json.dumps(args) + "\n")
(run / "checkpoints").mkdir(exist_ok=True)
(run / "checkpoints" / "last.ckpt").write_text("state after epoch 1")
if behaviour == "raise":
    raise RuntimeError("injected failure in epoch 2")
if behaviour == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
if behaviour == "hang":
    (run / "started").write_text("")
    time.sleep(600)
block = {"add_auc": 50.0, "adds_auc": 60.0, "add_or_adds_auc": 55.0, "add_lt_1cm": 10.0,
         "add_lt_2cm": 20.0, "adds_lt_1cm": 15.0, "adds_lt_2cm": 25.0, "count": 3,
         "depth_add": 0.1}
(run / "test").mkdir(exist_ok=True)
metrics = {"all": block, "mean_of_objects": block, "per_object": {"cube": block},
           "run": {"preset": "tiny"}}
(run / "test" / "metrics.json").write_text(json.dumps(metrics))
(run / "test" / "per_object.json").write_text(json.dumps([{"object": "cube", **block}]))
(run / "config_resolved.yaml").write_text("preset: tiny\nseed: 0\ndata: {source: synthetic}\n")
"""

#: Rows of the test sweep: label -> the override that selects the variant (also the marker the
#: stand-in trainer looks for in its command line to decide how to behave).
ROWS = {"A": "model=m2p1", "B": "model=m2p2", "C": "model=m4p2"}


def _write_sweep(path: Path, rows: dict[str, str]) -> Path:
    lines = ["name: reliability_sweep", "title: reliability sweep", "per_object: false",
             "overrides: [seed=0]", "rows:"]  # fmt: skip
    for label, override in rows.items():
        lines += [f"  - label: {label}", f"    overrides: ['{override}']"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def key_cache(tmp_path_factory) -> Path:
    """The job keys of the valid rows, composed once (each test copies them into its root)."""
    root = tmp_path_factory.mktemp("keys")
    spec = sweep.load_sweep(_write_sweep(root / "s.yaml", ROWS))
    from dttd.reports.report import expand_all

    expand_all([spec], "tiny", root)
    return root / "job_keys.json"


@pytest.fixture
def fake_sweep(tmp_path, monkeypatch, key_cache):
    """``(run(plan, rows=ROWS, command="run") -> (exit code, stderr), root, reports, sweep file)``."""
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE_TRAIN)
    monkeypatch.setattr(sweep, "TRAIN_SCRIPT", script)
    root, reports = tmp_path / "sweeps", tmp_path / "reports"
    root.mkdir()
    shutil.copy(key_cache, root / "job_keys.json")
    sweep_file = tmp_path / "reliability_sweep.yaml"

    def run(plan: dict[str, str] | None = None, rows=ROWS, command="run"):
        _write_sweep(sweep_file, rows)
        monkeypatch.setenv("FAKE_TRAIN_PLAN", json.dumps(plan or {}))
        argv = [command, str(sweep_file), "--scale", "tiny", "--root", str(root),
                "--reports", str(reports), "--no-figures", "--data-dir", str(tmp_path / "d")]  # fmt: skip
        return main(argv)

    return run, root, reports, sweep_file


def _job_dirs(root: Path) -> dict[str, Path]:
    """Row label -> job directory (from the runner's job.json records)."""
    out = {}
    for record in root.glob("jobs/*/job.json"):
        out[json.loads(record.read_text())["row"]] = record.parent
    return out


def _launches(directory: Path) -> int:
    """How many times the runner launched the job (its ``runner.log`` has one ``$`` line each)."""
    log = directory / "runner.log"
    if not log.exists():
        return 0
    return sum(line.startswith("$ ") for line in log.read_text().splitlines())


def _rows(reports: Path) -> dict[str, dict]:
    with open(reports / "reliability_sweep.csv", newline="") as f:
        return {r["variant"]: r for r in csv.DictReader(f)}


def _stamps(dirs: dict[str, Path], labels) -> dict[str, float]:
    return {k: (dirs[k] / "test" / "metrics.json").stat().st_mtime_ns for k in labels}


def _status_column(reports: Path, label: str) -> str:
    md = (reports / "reliability_sweep.md").read_text()
    return next(line for line in md.splitlines() if line.startswith(f"| {label} "))


def test_invalid_override_in_one_job(fault_case, fake_sweep, capsys):
    run, root, reports, _ = fake_sweep
    rows = {**ROWS, "B": "model.modality_layers=abc", "C": "+model.modality_layer=3"}
    code = run(rows=rows)
    err = capsys.readouterr().err
    dirs = _job_dirs(root)
    table = _rows(reports)
    ok = (
        code == 1
        and "model.modality_layers" in err
        and "abc" in err
        and "model.modality_layer" in err
        and "did you mean 'modality_layers'" in err
        and set(dirs) == {"A"}  # the invalid jobs were never launched
        and table["A"]["state"] == "done"
        and table["B"]["state"] == table["C"]["state"] == "failed"
        and "invalid config" in _status_column(reports, "B")
    )
    fault_case.record(
        "sweep: invalid override in one job",
        "clear_error" if ok else "failed",
        f"exit {code}; {err.strip().splitlines()[0][:160] if err.strip() else 'no message'}; "
        f"launched {sorted(dirs)}; states { {k: v['state'] for k, v in table.items()} }",
    )

    stamp = _stamps(dirs, "A")
    code = run(rows={**rows, "B": ROWS["B"]})  # B fixed; C still invalid
    dirs = _job_dirs(root)
    table = _rows(reports)
    fault_case.recovered(
        "sweep: re-run after fixing the invalid job",
        code == 1
        and set(dirs) == {"A", "B"}
        and _stamps(dirs, "A") == stamp
        and _launches(dirs["A"]) == 1
        and _launches(dirs["B"]) == 1
        and [table[k]["state"] for k in "ABC"] == ["done", "done", "failed"],
        f"launches A={_launches(dirs['A'])} B={_launches(dirs['B'])}; "
        f"states { {k: v['state'] for k, v in table.items()} }",
    )


def test_exception_mid_training(fault_case, fake_sweep):
    run, root, reports, _ = fake_sweep
    code = run({ROWS["B"]: "raise"})
    dirs = _job_dirs(root)
    table = _rows(reports)
    log = (dirs["B"] / "runner.log").read_text()
    status = _status_column(reports, "B")
    fault_case.recovered(
        "sweep: job raises mid-training, others finish",
        code == 1
        and [table[k]["state"] for k in "ABC"] == ["done", "failed", "done"]
        and "injected failure" in log
        and "exit 1" in status
        and "runner.log" in status,
        f"exit {code}; B: {status.split('|')[-2].strip()[:160]}",
    )
    stamps = _stamps(dirs, "AC")
    code = run()
    dirs = _job_dirs(root)
    resumed = json.loads((dirs["B"] / "invocations.txt").read_text().splitlines()[-1])
    fault_case.recovered(
        "sweep: re-run finishes only the failed job (resumed)",
        code == 0
        and _stamps(dirs, "AC") == stamps
        and [_launches(dirs[k]) for k in "ABC"] == [1, 2, 1]
        and f"ckpt_path={dirs['B'] / 'checkpoints' / 'last.ckpt'}" in resumed
        and all(r["state"] == "done" for r in _rows(reports).values()),
        f"exit {code}; launches {[_launches(dirs[k]) for k in 'ABC']}",
    )


def test_job_process_killed(fault_case, fake_sweep):
    run, root, reports, _ = fake_sweep
    code = run({ROWS["B"]: "kill"})
    dirs = _job_dirs(root)
    status = _status_column(reports, "B")
    table = _rows(reports)
    fault_case.recovered(
        "sweep: job process SIGKILLed (OOM killer), others finish",
        code == 1
        and [table[k]["state"] for k in "ABC"] == ["done", "failed", "done"]
        and "killed by SIGKILL" in status,
        f"exit {code}; B: {status.split('|')[-2].strip()[:160]}",
    )
    stamps = _stamps(dirs, "AC")
    code = run()
    dirs = _job_dirs(root)
    fault_case.recovered(
        "sweep: re-run after a killed job finishes only it",
        code == 0
        and _stamps(dirs, "AC") == stamps
        and [_launches(dirs[k]) for k in "ABC"] == [1, 2, 1],
        f"exit {code}; launches {[_launches(dirs[k]) for k in 'ABC']}",
    )


def test_runner_killed_while_a_job_runs(fault_case, fake_sweep, tmp_path):
    run, root, reports, sweep_file = fake_sweep
    _write_sweep(sweep_file, ROWS)
    code = (
        "import sys; from pathlib import Path; import dttd.reports.sweep as s; "
        f"s.TRAIN_SCRIPT = Path({str(tmp_path / 'fake_train.py')!r}); "
        "from dttd.reports.__main__ import main; sys.exit(main(sys.argv[1:]))"
    )
    argv = ["run", str(sweep_file), "--scale", "tiny", "--root", str(root), "--reports",
            str(reports), "--no-figures"]  # fmt: skip
    env = {**os.environ, "FAKE_TRAIN_PLAN": json.dumps({ROWS["B"]: "hang"})}
    proc = subprocess.Popen([sys.executable, "-c", code, *argv], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        while not list(root.glob("jobs/*/started")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the runner ended before the hanging job started"
            time.sleep(0.1)
        assert list(root.glob("jobs/*/started")), "the hanging job never started"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the runner and its job: a machine going down
        proc.wait(timeout=30)
    dirs = _job_dirs(root)
    assert set(dirs) == {"A", "B"}
    assert json.loads((dirs["B"] / "job.json").read_text())["status"] == "running"
    stamp = _stamps(dirs, "A")

    assert run(command="tables") == 0
    table = _rows(reports)
    fault_case.recovered(
        "sweep: runner SIGKILLed mid-job, tables still build",
        [table[k]["state"] for k in "ABC"] == ["done", "incomplete", "missing"]
        and _stamps(dirs, "A") == stamp,
        f"states { {k: v['state'] for k, v in table.items()} }",
    )
    code = run()
    dirs = _job_dirs(root)
    resumed = json.loads((dirs["B"] / "invocations.txt").read_text().splitlines()[-1])
    fault_case.recovered(
        "sweep: re-run after the runner was killed runs only the rest",
        code == 0
        and _stamps(dirs, "A") == stamp
        and [_launches(dirs[k]) for k in "ABC"] == [1, 2, 1]
        and f"ckpt_path={dirs['B'] / 'checkpoints' / 'last.ckpt'}" in resumed
        and all(r["state"] == "done" for r in _rows(reports).values()),
        f"exit {code}; launches {[_launches(dirs[k]) for k in 'ABC']}",
    )


def test_truncated_metrics_json(fault_case, fake_sweep):
    run, root, reports, _ = fake_sweep
    assert run() == 0
    dirs = _job_dirs(root)
    metrics = dirs["B"] / "test" / "metrics.json"
    metrics.write_text(metrics.read_text()[:40])  # a write cut short (full disk, killed)
    stamps = _stamps(dirs, "AC")

    assert run(command="tables") == 0
    table = _rows(reports)
    status = _status_column(reports, "B")
    fault_case.recovered(
        "sweep: truncated metrics.json of one job, tables build",
        [table[k]["state"] for k in "ABC"] == ["done", "failed", "done"]
        and "metrics.json" in status
        and job_status(dirs["B"]).state == "failed",
        f"B: {status.split('|')[-2].strip()[:160]}",
    )
    code = run()
    dirs = _job_dirs(root)
    fault_case.recovered(
        "sweep: re-run redoes only the job with the corrupt output",
        code == 0
        and _stamps(dirs, "AC") == stamps
        and [_launches(dirs[k]) for k in "ABC"] == [1, 2, 1]
        and (dirs["B"] / "test" / "metrics.json.corrupt").is_file()
        and job_status(dirs["B"]).state == "done",
        f"exit {code}; launches {[_launches(dirs[k]) for k in 'ABC']}",
    )
