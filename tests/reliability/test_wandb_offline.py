"""W&B without network and without an account: never hangs, never loses the local run.

Every case runs in a subprocess with a wall-clock timeout (a hang fails the test instead of hanging
CI), ``HOME`` in a temporary directory (no ``~/.netrc``), no ``WANDB_API_KEY`` unless the case
gives a fake one, and ``WANDB_BASE_URL`` pointing at a closed port.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import dttd.lit.config  # noqa: F401  (registers the schemas the compose API needs)

REPO = Path(__file__).resolve().parents[2]
DEAD_SERVER = "http://127.0.0.1:9"  # the discard port: nothing listens, connections are refused
TINY = ("experiment=tiny", "callbacks.progress_bar.refresh_rate=0")

#: Starts the configured loggers exactly as a run does (dttd.lit.loggers.build_loggers) and reports
#: what it got and how long it took, as one JSON line per case.
BUILD_LOGGERS = r"""
import json, os, sys, time, warnings
from hydra import compose, initialize_config_dir
from omegaconf import open_dict
import dttd.lit.config  # noqa: F401
from dttd.lit.loggers import build_loggers

conf, out, cases = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
for name, overrides, env in cases:
    os.environ.pop("WANDB_MODE", None)  # Lightning sets it for an offline run: start clean
    os.environ.pop("WANDB_API_KEY", None)
    os.environ.update(env)
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("train", overrides=["experiment=tiny", "logger=wandb", *overrides])
    with open_dict(cfg):
        cfg.paths.output_dir = os.path.join(out, name)
        cfg.paths.work_dir = out
    os.makedirs(cfg.paths.output_dir, exist_ok=True)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        (logger,) = build_loggers(cfg, None)
    seconds = time.perf_counter() - start
    run = logger.experiment
    mode = getattr(run.settings, "mode", "?")
    offline = bool(getattr(run.settings, "_offline", False)) or mode in ("offline", "dryrun")
    run.finish()
    import wandb
    wandb.teardown()  # forget this case's settings (wandb keeps them process-wide)
    print(json.dumps({"case": name, "seconds": seconds, "offline": offline, "mode": mode,
                      "dir": str(run.dir), "warnings": [str(w.message) for w in caught]}),
          flush=True)
"""


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_") and k != "NETRC"}
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    env.update(HOME=str(home), WANDB_BASE_URL=DEAD_SERVER, WANDB_SILENT="true",
               OMP_NUM_THREADS="1", **extra)  # fmt: skip
    return env


@pytest.mark.slow
def test_loggers_start_offline_or_fall_back_quickly(fault_case, tmp_path):
    fake_key = "local-" + "0" * 40
    cases = [
        ("offline_default", [], {}),
        ("online_no_key", ["logger.wandb.offline=false"], {}),
        ("online_env_no_key", [], {"WANDB_MODE": "online"}),
        ("online_key_dead_server", ["logger.wandb.offline=false"], {"WANDB_API_KEY": fake_key}),
        ("online_key_blackholed_server", ["logger.wandb.offline=false"],
         {"WANDB_API_KEY": fake_key, "WANDB_BASE_URL": "http://10.255.255.1:9"}),
    ]  # fmt: skip
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", BUILD_LOGGERS, str(REPO / "conf"), str(tmp_path / "out"),
             json.dumps(cases)],
            cwd=REPO, env=_env(tmp_path), capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        for name, *_ in cases:
            fault_case.record(f"wandb: {name}", "failed", "hung: no answer within 180 s")
        return
    results = {r["case"]: r for r in map(json.loads, proc.stdout.splitlines()) if r}
    for name, _, _ in cases:
        r = results.get(name)
        if r is None:
            fault_case.record(f"wandb: {name}", "failed",
                              f"no logger (exit {proc.returncode}): {proc.stderr[-400:]}")  # fmt: skip
            continue
        warned = any("OFFLINE" in w for w in r["warnings"])
        in_run_dir = Path(r["dir"]).is_relative_to(tmp_path / "out" / name)
        ok = (
            r["offline"] and in_run_dir and r["seconds"] < 30 and (warned or name.startswith("off"))
        )
        detail = f"offline run in {r['seconds']:.1f} s" + (
            f"; warning: {next(w for w in r['warnings'] if 'OFFLINE' in w)[:150]}" if warned else ""
        )
        fault_case.recovered(f"wandb: {name.replace('_', ' ')}", ok, detail)
    assert time.perf_counter() - start < 180


def _train_cli(tmp_path: Path, data: Path, env: dict, *overrides: str, timeout: float = 300):
    run_dir = tmp_path / "run"
    command = [sys.executable, str(REPO / "src" / "train.py"), *TINY, f"paths.data_dir={data}",
               f"hydra.run.dir={run_dir}", *overrides]  # fmt: skip
    proc = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip
    return proc, run_dir


def _local_outputs(run_dir: Path) -> list[str]:
    wanted = ["checkpoints/last.ckpt", "checkpoints/best.ckpt", "test/metrics.json",
              "test/per_object.md"]  # fmt: skip
    missing = [w for w in wanted if not (run_dir / w).is_file()]
    if not list((run_dir / "wandb").glob("offline-run-*")):
        missing.append("wandb/offline-run-*")
    return missing


@pytest.mark.parametrize(
    ("case", "key"),
    [
        ("wandb: online run, no account, no network: local run complete", None),
        pytest.param(
            "wandb: online run, API key, server down: local run complete",
            "local-" + "1" * 40,
            marks=pytest.mark.slow,
        ),
    ],
)
def test_online_training_run_without_network_keeps_the_local_run(fault_case, tmp_path, case, key):
    env = _env(tmp_path, **({"WANDB_API_KEY": key} if key else {}))
    start = time.perf_counter()
    try:
        proc, run_dir = _train_cli(tmp_path, tmp_path / "data", env, "logger=wandb",
                                   "logger.wandb.offline=false")  # fmt: skip
    except subprocess.TimeoutExpired:
        fault_case.record(case, "failed", "training hung (no exit within 300 s)")
        return
    seconds = time.perf_counter() - start
    missing = _local_outputs(run_dir)
    warned = "OFFLINE" in proc.stderr
    fault_case.recovered(
        case,
        proc.returncode == 0 and not missing and warned,
        f"exit {proc.returncode} in {seconds:.0f} s; missing {missing}; "
        f"warned {warned}: {proc.stderr[-300:] if proc.returncode else ''}",
    )
