"""Every model other than DTTDNet's variants through the run's life: train, resume, evaluate
from its checkpoint, predict on unlabeled frames (DTTDNet's own runs are tested throughout)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from tests.compose import CONF
from tests.lit.test_predict import _unlabeled_copy

from dttd.jobs.run import evaluate, train

from .conftest import main_dataset_root

OTHER_MODELS = sorted(
    p.stem for p in (CONF / "model").glob("*.yaml") if not re.fullmatch(r"m\d+p\d+", p.stem)
)


def test_there_is_another_model():
    assert "densefusion" in OTHER_MODELS


@pytest.mark.slow  # tests/models/test_contract.py builds, runs and trains every model quickly
@pytest.mark.parametrize("model", OTHER_MODELS)
def test_train_resume_evaluate_and_predict(model, tiny_cfg, tiny_data_dir, tmp_path):
    run = train(tiny_cfg(f"model={model}", output_dir=tmp_path / "run"))
    written = json.loads((tmp_path / "run" / "test" / "metrics.json").read_text())
    assert written["run"]["net"]["_target_"] == tiny_cfg(f"model={model}").model._target_
    assert written["run"]["cdl"]["reference"] == "none"

    resumed = train(
        tiny_cfg(
            f"model={model}",
            f"ckpt_path={run['last_ckpt']}",
            "trainer.max_epochs=2",
            output_dir=tmp_path / "resumed",
        )
    )
    assert resumed["metrics"]["test/add_auc"] >= 0

    # A checkpoint without its run's .hydra/ dir: the network comes from its hyperparameters,
    # whatever eval.yaml's default model is.
    ev = evaluate(
        tiny_cfg(f"ckpt_path={run['best_ckpt']}", name="eval", output_dir=tmp_path / "ev")
    )
    for key in ("test/add_auc", "test/adds_auc"):
        assert ev["metrics"][key] == pytest.approx(run["metrics"][key]), key
    evaluated = json.loads((tmp_path / "ev" / "test" / "metrics.json").read_text())
    assert evaluated["run"]["net"] == written["run"]["net"]

    dataset_root = main_dataset_root(tiny_data_dir)
    frames = _unlabeled_copy(dataset_root, tmp_path / "unlabeled")
    evaluate(
        tiny_cfg(
            f"ckpt_path={run['last_ckpt']}",
            f"frames_dir={tmp_path / 'unlabeled'}",
            "overlays=false",
            name="eval",
            output_dir=tmp_path / "pred",
        )
    )
    poses = json.loads((tmp_path / "pred" / "predictions" / "poses.json").read_text())
    assert sorted(poses) == sorted(frames)
    for obj in (o for objs in poses.values() for o in objs if "pose" in o):
        R = np.asarray(obj["R"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
