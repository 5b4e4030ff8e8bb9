"""CLI of the sweeps and reports (``make ablation`` / ``make ablation-tables`` call it).

    python -m dttd.reports run [SWEEP ...] [--scale cpu|paper|tiny]   # run missing jobs, then report
    python -m dttd.reports tables [SWEEP ...] [--scale ...]           # rebuild reports, run nothing
    python -m dttd.reports estimate [SWEEP ...] [--scale ...]         # what `run` would do, how long
    python -m dttd.reports multirun SWEEP [--scale ...]               # equivalent plain Hydra multiruns
    python -m dttd.reports snapshot [SWEEP ...] [--scale ...]         # tables -> docs/results/<scale>/

SWEEP is a name in ``sweeps/`` (default: every file there) or a path. Sweep outputs go to
``outputs/sweeps/<scale>/jobs/<key>/`` (``--root``), reports to ``reports/<scale>/``
(``--reports``). ``-o KEY=VALUE`` adds a job override (part of the job's identity, e.g.
``-o data.root=/data/DTTD_Mobile``); ``--set seed=0`` replaces a sweep's own override of that key
(here: one seed instead of three); ``--runtime`` adds an override that does not change results.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dttd.reports.sweep import (
    DEFAULT_WORKERS,
    REPO,
    RUNTIME_OVERRIDES,
    SCALES,
    SWEEPS_DIR,
    RunOptions,
    describe_job,
    format_duration,
    load_sweep,
    multirun_commands,
    parse_gpus,
    plan_run,
    replace_overrides,
    run_jobs,
    usable_cores,
    visible_gpus,
)

#: Every sweep file (``make ablation`` runs them all), in a stable order.
DEFAULT_SWEEPS = tuple(sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml")))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m dttd.reports", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True)
    for name in ("run", "tables", "estimate", "multirun", "snapshot"):
        s = sub.add_parser(name)
        s.add_argument("sweeps", nargs="*", default=list(DEFAULT_SWEEPS))
        s.add_argument("--scale", choices=sorted(SCALES), default="cpu")
        s.add_argument("--root", type=Path, default=None, help="sweep outputs (jobs/<key>/)")
        s.add_argument("--reports", type=Path, default=None, help="where tables/figures go")
        s.add_argument("-o", "--override", action="append", default=[], dest="extra")
        s.add_argument("--set", action="append", default=[], dest="replace")
        s.add_argument("--data-dir", type=Path, default=None,
                       help="where synthetic datasets are generated (paths.data_dir)")  # fmt: skip
        s.add_argument("--no-figures", action="store_true")
    sub.choices["snapshot"].add_argument(
        "--out", type=Path, default=None, help="snapshot folder (default docs/results/<scale>)"
    )
    run = sub.choices["run"]
    run.add_argument("--runtime", action="append", default=[], help="result-neutral override")
    run.add_argument("--launcher", default=None,
                     help="Hydra launcher (joblib, slurm_gpu, submitit_slurm, ...): every pending "
                          "job goes to it in one multirun")  # fmt: skip
    run.add_argument("--launcher-option", action="append", default=[], dest="launcher_options",
                     help="a hydra.launcher.* setting, e.g. hydra.launcher.n_jobs=2 or "
                          "hydra.launcher.partition=gpu")  # fmt: skip
    run.add_argument("--timeout", type=float, default=None, help="seconds per job")
    run.add_argument("--threads", type=int, default=None, help="OMP threads per job")
    run.add_argument("--workers", type=int, default=None,
                     help="local jobs at once (default per scale: cpu/smoke 2, paper/tiny 1, or "
                          "one per GPU with --gpus; at most one per core); each gets "
                          "cores/workers threads")  # fmt: skip
    run.add_argument("--gpus", default="auto",
                     help="GPU ids for the local workers, e.g. 0,1: worker i runs on "
                          "gpus[i %% len] (CUDA_VISIBLE_DEVICES); auto (default): every visible "
                          "GPU, none without CUDA; none: leave CUDA_VISIBLE_DEVICES alone")  # fmt: skip
    return p


def _gpus(args) -> tuple[str, ...] | None:
    """``--gpus``: the ids the local workers run on (None: no assignment)."""
    text = str(getattr(args, "gpus", "none"))
    if getattr(args, "launcher", None) or text == "none":
        return None
    if text == "auto":
        return visible_gpus() or None
    try:
        return parse_gpus(text)
    except ValueError as err:
        raise SystemExit(f"error: {err}") from None


def _paths(args) -> tuple[Path, Path, Path]:
    root = args.root or REPO / "outputs" / "sweeps" / args.scale
    reports = args.reports or REPO / "reports" / args.scale
    data_dir = args.data_dir or REPO / "data"
    return root, reports, data_dir


def _runtime(args, data_dir: Path) -> tuple[str, ...]:
    extra = [f"paths.data_dir={data_dir}"] if args.data_dir else []
    # A user's --runtime logger=wandb replaces the default logger=csv (no repeated keys).
    return tuple(replace_overrides(RUNTIME_OVERRIDES, [*extra, *getattr(args, "runtime", [])]))


def _workers(args) -> int:
    """Local jobs at once: ``--workers``, else the scale's default, at most one per core; a
    launcher runs the jobs its own way."""
    if getattr(args, "launcher", None):
        return 1
    requested = getattr(args, "workers", None)
    if requested is not None and requested < 1:
        raise SystemExit(f"error: --workers must be at least 1, got {requested}")
    explicit_gpus = str(getattr(args, "gpus", "auto")) not in ("auto", "none")
    default = len(_gpus(args) or ()) if explicit_gpus else DEFAULT_WORKERS[args.scale]
    return max(1, min(requested or default, usable_cores()))


def _print_plan(plan, scale: str, command: str) -> None:
    shared = {k: v for k, v in plan.shared.items() if len(v) > 1}
    done = len(plan.jobs) - len(plan.todo) - len(plan.running) - len(plan.invalid)
    running = f", {len(plan.running)} running in another runner" if plan.running else ""
    invalid = f", {len(plan.invalid)} with an invalid config (not run)" if plan.invalid else ""
    print(f"{len(plan.jobs)} distinct jobs ({sum(len(v) for v in plan.shared.values())} table "
          f"cells; {len(shared)} jobs serve several tables), {done} finished{running}{invalid}, "
          f"{len(plan.todo)} to run.")  # fmt: skip
    if plan.datasets_to_generate:
        print(f"{len(plan.datasets_to_generate)} synthetic datasets to generate: "
              + ", ".join(plan.datasets_to_generate))  # fmt: skip
    finish = time.strftime("%H:%M", time.localtime(time.time() + plan.estimate_seconds))
    at_once = f", {plan.workers} at a time" if plan.workers > 1 else ""
    budgeted = [j for j in plan.todo if j.budget_s is not None and j.key not in plan.todo_seconds]
    per_job = f"median job {format_duration(plan.seconds_per_job)}"
    if budgeted:  # main jobs: they train until their time budget is spent
        per_job = (f"{len(budgeted)} jobs with a time budget at it plus the test stage, the "
                   f"others at the {per_job}")  # fmt: skip
    print(f"Estimate: {format_duration(plan.estimate_seconds)} at the {scale} scale "
          f"({per_job}{at_once}, "
          f"{format_duration(plan.seconds_per_dataset)} per new dataset; done ~{finish}).")  # fmt: skip
    if plan.done_seconds and command in ("run", "estimate"):
        print(f"From nothing: about {format_duration(plan.from_nothing_seconds)} of jobs "
              f"({len(plan.done_seconds)} finished jobs' recorded times, "
              f"{plan.workers} at a time, plus the estimate of the others).")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    root, reports_dir, data_dir = _paths(args)
    try:
        specs = [load_sweep(name) for name in args.sweeps]
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.command == "multirun":
        for spec in specs:
            print(f"# {spec.name}: {spec.title}")
            print("\n".join(multirun_commands(spec, args.scale, args.extra)))
        return 0

    from dttd.reports.report import build_reports, expand_all

    print(f"Expanding {', '.join(s.name for s in specs)} at the {args.scale} scale "
          f"(sweep files in {SWEEPS_DIR}) ...", flush=True)  # fmt: skip
    try:
        jobs, datasets = expand_all(specs, args.scale, root, extra=args.extra, replace=args.replace)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    workers = _workers(args)
    plan = plan_run(jobs, datasets, root, args.scale, data_dir, workers=workers)
    _print_plan(plan, args.scale, args.command)
    for job in plan.invalid:  # before any work: these are never launched, the others are
        print(f"error: {describe_job(job)}: invalid config, not run: {job.error}", file=sys.stderr)
    if args.command == "estimate":
        for job in plan.todo:
            print(f"  to run: {describe_job(job)}  -> {root / 'jobs' / job.key}")
        return 0
    if args.command == "run" and plan.todo:
        options = RunOptions(
            runtime=_runtime(args, data_dir),
            launcher=args.launcher,
            launcher_options=tuple(args.launcher_options),
            timeout=args.timeout,
            threads=args.threads,
            workers=workers,
            data_dir=data_dir,
            gpus=_gpus(args),
        )
        run_jobs(plan, root, options, echo=lambda line: print(line, flush=True))
    if args.command == "snapshot":
        from dttd.reports.snapshot import write_snapshot

        out = args.out or REPO / "docs" / "results" / args.scale
        command = ["python", "-m", "dttd.reports", *(argv if argv is not None else sys.argv[1:])]
        files = write_snapshot(
            lambda tmp: build_reports(
                specs, jobs, root, tmp, args.scale, figures=not args.no_figures
            ),
            out,
            command,
        )
        print(f"Snapshot in {out} ({len(files)} files)")
        return 0
    report = build_reports(specs, jobs, root, reports_dir, args.scale, figures=not args.no_figures)
    print(f"Reports in {reports_dir} ({len(report.files)} files):")
    for name, table in report.tables.items():
        gaps = [row for row in table.method_rows if row.state != "done"]
        baseline = " (+ baseline)" if len(table.rows) > len(table.method_rows) else ""
        print(
            f"  {name}: {len(table.method_rows)} rows{baseline}"
            + (f", {len(gaps)} incomplete" if gaps else "")
        )
    for name, reason in report.skipped.items():
        print(f"  figure {name} not drawn: {reason}")
    failed = [
        r for r in report.tables.values() for row in r.rows if row.state in ("failed", "partial")
    ]
    return 1 if args.command == "run" and failed else 0


if __name__ == "__main__":
    sys.exit(main())
