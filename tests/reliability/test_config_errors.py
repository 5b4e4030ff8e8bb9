"""Configs: unknown keys, wrong types, unknown group options, missing dataset roots, an eval
checkpoint of another variant: each a clear message naming the key (or file) before any work.

"Before any work" is checked by side effects: no dataset is generated or read
(``build_datamodule`` / the datamodule's ``prepare_data`` is never reached where the config is the
problem), no training starts, and for compose-time errors not even the output directory exists.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import dttd.lit.config  # noqa: F401  (registers the schemas and resolvers)
from dttd.jobs import run as lit_run
from dttd.lit.config import ConfigError, resolved_container

from ..compose import compose_config

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
TINY = ["experiment=tiny", "logger=none", "callbacks.progress_bar.refresh_rate=0"]


def _compose(overrides, tmp_path: Path, name: str = "train", base=None):
    if base is None:
        base = TINY if name == "train" else ["experiment=tiny", "logger=none"]
    return compose_config([*base, *overrides], tmp_path / "run", tmp_path / "data", name=name)


@pytest.fixture
def no_work(monkeypatch):
    """Records whether a run got as far as building its data (it must not, for a bad config)."""
    calls = []
    real = lit_run.build_datamodule

    def spy(data_cfg):
        calls.append("build_datamodule")
        return real(data_cfg)

    monkeypatch.setattr(lit_run, "build_datamodule", spy)
    return calls


# (case, override, expected exception, strings the message must name)
COMPOSE_ERRORS = [
    ("unknown model key", "model.modality_layer=3", ["model.modality_layer"]),
    ("unknown trainer key", "trainer.max_epoch=1", ["trainer.max_epoch"]),
    ("unknown data key", "data.batchsize=2", ["data.batchsize"]),
    ("unknown group option", "model=m9p9", ["m9p9", "m8p4", "m2p1"]),  # the valid options too
    ("wrong type, model bool", "model.gff=maybe", ["model.gff", "maybe"]),
    ("wrong type, model int", "model.modality_layers=abc", ["model.modality_layers", "abc"]),
]


@pytest.mark.parametrize(("case", "override", "mentions"), COMPOSE_ERRORS, ids=lambda v: str(v))
def test_compose_time_errors(fault_case, tmp_path, case, override, mentions):
    with fault_case.expect_error(f"config: {case} ({override})", ConfigCompositionException,
                                 mentions=mentions):  # fmt: skip
        _compose([override], tmp_path)
    assert not (tmp_path / "run").exists() and not (tmp_path / "data").exists()


# Composed fine, refused by validate_config at the start of train(): nothing built yet.
VALIDATE_ERRORS = [
    ("appended unknown model key", "+model.modality_layer=3",
     ["model.modality_layer", "did you mean 'modality_layers'"]),
    ("appended unknown trainer key", "+trainer.max_epoch=1",
     ["trainer.max_epoch", "did you mean 'max_epochs'"]),
    ("appended unknown data key", "+data.batchsize=2", ["data.batchsize", "batch_size"]),
    ("wrong type, data int", "data.batch_size=abc", ["data.batch_size", "abc"]),
    ("wrong type, top-level gff", "+gff=maybe", ["gff", "maybe"]),
    # values of the right type out of their range (dttd.lit.config.VALUE_RANGES)
    ("batch size 0", "data.batch_size=0", ["data.batch_size=0", "integer >= 1"]),
    ("negative learning rate", "optim.lr=-1", ["optim.lr=-1", "> 0"]),
    ("no points", "model.num_points=0", ["model.num_points=0", ">= 1"]),
    ("epochs not a number", "trainer.max_epochs=abc", ["trainer.max_epochs='abc'", "integer"]),
    ("crop size not a multiple of 8", "data.crop_size=7", ["data.crop_size=7", "multiple of 8"]),
    ("negative ray tolerance", "model.copy_ray_tolerance=-0.01",
     ["model.copy_ray_tolerance=-0.01", ">= 0"]),
    ("learning-rate scale 0", "+optim.lr_scale.AppearanceCopyClassifier=0",
     ["optim.lr_scale", "> 0"]),
]  # fmt: skip


@pytest.mark.parametrize(("case", "override", "mentions"), VALIDATE_ERRORS, ids=lambda v: str(v))
def test_validation_errors_before_any_work(fault_case, tmp_path, no_work, case, override, mentions):
    cfg = _compose([override], tmp_path)
    with fault_case.expect_error(f"config: {case} ({override})", ConfigError, mentions=mentions):
        lit_run.train(cfg)
    assert no_work == [], "the run built its data before refusing the config"
    assert not (tmp_path / "run").exists() and not (tmp_path / "data").exists()


# Values out of range in the data config: refused when the DataModule is built, before any
# frame is generated.
DATA_VALUE_ERRORS = [
    ("noise strength below 0", "data.synthetic.lidar.strength=-1",
     ["data.synthetic", "strength", "-1"]),
    ("training noise range reversed", "+data.synthetic.train_strength_range=[2,1]",
     ["data.synthetic", "train_strength_range", "[2, 1]"]),
    ("no validation frames", "data.val_frames=0", ["data.val_frames", "0"]),
    ("extra set without a generator config", "+data.extra_sets.low.trian=true",
     ["data.extra_sets.low", "synthetic"]),
]  # fmt: skip


@pytest.mark.parametrize(("case", "override", "mentions"), DATA_VALUE_ERRORS, ids=lambda v: str(v))
def test_data_values_refused_before_any_data(fault_case, tmp_path, case, override, mentions):
    cfg = _compose([override], tmp_path)
    # Hydra's instantiate wraps the DataModule's ValueError, keeping its message.
    with fault_case.expect_error(f"config: {case} ({override})", Exception, mentions=mentions):
        lit_run.train(cfg)
    assert not (tmp_path / "data").exists(), "data was generated before refusing the config"


def _cli(script: str, *overrides: str, tmp_path: Path, timeout: float = 120):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)  # what a user sees: Hydra's short error, not a traceback
    return subprocess.run(
        [sys.executable, str(REPO / "src" / script), *overrides,
         f"paths.data_dir={tmp_path / 'data'}", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("case", "override", "mentions"),
    [
        ("CLI: unknown key", "model.modality_layer=3", ["model.modality_layer"]),
        pytest.param(
            "CLI: wrong type",
            "data.batch_size=abc",
            ["data.batch_size", "abc"],
            marks=pytest.mark.slow,
        ),
    ],
)
def test_cli_refuses_before_any_work(fault_case, tmp_path, case, override, mentions):
    proc = _cli("train.py", *TINY, override, tmp_path=tmp_path)
    text = proc.stdout + proc.stderr
    missing = [m for m in mentions if m not in proc.stderr]
    worked = [p for p in ("data", "run/checkpoints", "run/test") if (tmp_path / p).exists()]
    ok = proc.returncode != 0 and not missing and not worked and "Epoch" not in text
    fault_case.record(
        f"config: {case} ({override})",
        "clear_error" if ok else "failed",
        f"exit {proc.returncode}; names {mentions}: {not missing}; work done: {worked}; "
        + (proc.stderr.strip().splitlines() or [""])[-1][:160],
    )


def test_missing_dataset_roots(fault_case, tmp_path, monkeypatch, no_work):
    for var in ("DTTD_MOBILE_ROOT", "YCB_VIDEO_ROOT"):
        monkeypatch.delenv(var, raising=False)
    missing = tmp_path / "no_such_release"
    for case, overrides, mentions in [
        ("data: dttd_mobile root missing", ["data=dttd_mobile", f"data.root={missing}"],
         [str(missing), "data.root"]),
        ("data: dttd_mobile root not set", ["data=dttd_mobile"], ["data.root", "DTTD_MOBILE_ROOT"]),
        ("data: ycb_video root missing", ["data=ycb_video", f"data.root={missing}"],
         [str(missing), "data.root"]),
    ]:  # fmt: skip
        with fault_case.expect_error(case, Exception, mentions=mentions):
            # The paper preset (real data); the tiny one sets synthetic-data options.
            lit_run.train(_compose(overrides, tmp_path, base=["experiment=paper", "logger=none"]))
        assert not (tmp_path / "run" / "checkpoints").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with fault_case.expect_error(
        "data: synthetic data.root without a dataset", Exception, mentions=[str(empty)]
    ):
        lit_run.train(_compose([f"data.root={empty}"], tmp_path))
    assert list(empty.iterdir()) == [], "a dataset was generated into a user-given root"
    assert not (tmp_path / "run" / "checkpoints").exists()


def _fake_training_run(run_dir: Path, cfg, net_cfg=None) -> Path:
    """A run directory as src/train.py leaves it: its config and a (weightless) checkpoint."""
    from dttd.lit.module import DTTDLitModule

    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / "checkpoints").mkdir()
    OmegaConf.save(cfg, run_dir / ".hydra" / "config.yaml")
    resolved = resolved_container(net_cfg if net_cfg is not None else cfg)
    module = DTTDLitModule(**lit_run._module_kwargs(resolved))
    ckpt = run_dir / "checkpoints" / "best.ckpt"
    torch.save({"state_dict": {}, "pytorch-lightning_version": "2.6.6", "epoch": 0,
                "global_step": 0, "hyper_parameters": dict(module.hparams),
                "dttd": {"num_classes": 3}}, ckpt)  # fmt: skip
    return ckpt


@pytest.mark.slow
def test_eval_checkpoint_of_another_variant_cli(fault_case, tmp_path):
    trained = _compose(["model=m2p1"], tmp_path / "t")
    ckpt = _fake_training_run(tmp_path / "train_run", trained)
    proc = _cli("eval.py", "experiment=tiny", "logger=none", f"ckpt_path={ckpt}", "model=m8p4",
                tmp_path=tmp_path)  # fmt: skip
    names = all(s in proc.stderr for s in ("m2p1", "m8p4", "model=m8p4"))
    worked = [p for p in ("data", "run/test") if (tmp_path / p).exists()]
    fault_case.record(
        "config: eval of an m2p1 checkpoint with model=m8p4",
        "clear_error" if proc.returncode != 0 and names and not worked else "failed",
        f"exit {proc.returncode}; work done {worked}; "
        + next((ln for ln in proc.stderr.splitlines() if "m8p4" in ln), proc.stderr[-200:])[:200],
    )


def test_eval_checkpoint_not_matching_its_run_config(fault_case, tmp_path, no_work):
    """A checkpoint copied into another run's directory: its weights are m8p4, the config m2p1."""
    run_cfg = _compose(["model=m2p1"], tmp_path / "t")
    ckpt = _fake_training_run(tmp_path / "run_a", run_cfg, net_cfg=_compose([], tmp_path / "u"))
    cfg = _compose([f"ckpt_path={ckpt}"], tmp_path, name="eval")
    with fault_case.expect_error(
        "config: eval checkpoint whose run config is another variant",
        ConfigError,
        mentions=[ckpt.name, "m2p1", "m8p4"],
    ):
        lit_run.evaluate(cfg)
    assert no_work == []
