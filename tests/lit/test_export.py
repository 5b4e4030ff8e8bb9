"""python -m dttd.export: ONNX with the pose selection, run by onnxruntime, against torch eager."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dttd import PosePredictor
from dttd.inference.export import ExportConfig, example_inputs, export_checkpoint, pose_parity
from dttd.inference.runners import onnx_runner
from dttd.jobs.run import train

from ..compose import compose_config
from .conftest import REPO, TINY, main_dataset_root

pytest.importorskip("onnxruntime")

#: The CPU preset's rotation recipe at tiny widths, so the graph holds every part it exports.
RECIPE = (
    "++model.rotation_repr=6d",
    "++model.center_points=true",
    "++model.symmetry_copies=72",
    "loss.symmetry_target=canonical",
    "++model.head_context=true",
    "++model.head_norm=true",
)
MODELS = {
    # m2p1 with the colour grid and the ray vote, m8p4 with the MLP colour field: both export
    "m2p1": (
        "model=m2p1",
        *RECIPE,
        "++model.copy_classifier=appearance",
        "++model.copy_grid_size=4",
        "++model.copy_ray_tolerance=0.01",
    ),
    "m8p4+GFF": ("model=m8p4", "+gff=true", *RECIPE, "++model.copy_classifier=appearance"),
    "densefusion": ("model=densefusion", *RECIPE[:4], "++model.refine_iterations=1"),
}


def _train(tiny_data_dir, out: Path, overrides) -> Path:
    cfg = compose_config([*TINY, "test=false", *overrides], out, tiny_data_dir)
    return Path(train(cfg)["last_ckpt"])


@pytest.mark.parametrize("name", sorted(MODELS))
def test_onnx_export_matches_torch_eager(name, tiny_data_dir, tmp_path):
    ckpt = _train(tiny_data_dir, tmp_path / "run", MODELS[name])
    if name == "densefusion":  # export the refined pose: start the refiner in the checkpoint
        import torch

        state = torch.load(ckpt, weights_only=True)
        key = next(k for k in state["state_dict"] if k.endswith("refine_active"))
        state["state_dict"][key] = torch.tensor(True)
        torch.save(state, ckpt)
    result = export_checkpoint(ExportConfig(ckpt_path=str(ckpt), output=str(tmp_path / "m.onnx")))
    assert result["rotation_deg"] <= 0.01 and result["translation_m"] <= 1e-4
    torch_predictor = PosePredictor.from_checkpoint(ckpt)
    onnx_predictor = PosePredictor.from_onnx(tmp_path / "m.onnx")
    assert onnx_predictor.num_points == torch_predictor.num_points
    assert onnx_predictor.class_names == torch_predictor.class_names
    # random inputs at several batch sizes (the object count is dynamic)
    runner, settings = onnx_runner(tmp_path / "m.onnx")
    for batch in (1, 5):
        args = example_inputs(batch, settings["num_points"], settings["crop_size"],
                              len(settings["class_names"]), seed=batch)  # fmt: skip
        R, t, conf = runner(*(a.numpy() for a in args))
        R_ref, t_ref, conf_ref = torch_predictor.runner(*(a.numpy() for a in args))
        rot, trans = pose_parity(R, t, R_ref, t_ref)
        assert rot <= 0.01 and trans <= 1e-4, (batch, rot, trans)
        assert R.shape == (batch, 3, 3) and np.allclose(conf, conf_ref, atol=1e-4)
    # real frames through both predictors
    root = main_dataset_root(tiny_data_dir)
    from .test_predictor import _frame

    for frame in (root / "config" / "test_data_list.txt").read_text().split():
        rgb, depth, label, K = _frame(root, frame)
        a, b = torch_predictor(rgb, depth, label, K), onnx_predictor(rgb, depth, label, K)
        assert list(a) == list(b)
        for obj in a:
            if a[obj].ok:
                rot, trans = pose_parity(a[obj].R[None], a[obj].t[None], b[obj].R[None],
                                         b[obj].t[None])  # fmt: skip
                assert rot <= 0.01 and trans <= 1e-4, (frame, obj, rot, trans)


def test_export_cli_writes_onnx_and_a_torch_export_program(tiny_data_dir, tmp_path):
    ckpt = _train(tiny_data_dir, tmp_path / "run", ("model=m2p1",))
    for fmt, suffix in (("onnx", ".onnx"), ("export", ".pt2")):
        proc = subprocess.run(
            [sys.executable, "-m", "dttd.export", f"ckpt_path={ckpt}", f"format={fmt}"],
            cwd=REPO, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-3000:]
        written = ckpt.parent.parent / "export" / f"{ckpt.stem}{suffix}"
        assert written.is_file() and f"wrote {written}" in proc.stdout
    import torch

    program = torch.export.load(str(ckpt.parent.parent / "export" / f"{ckpt.stem}.pt2"))
    predictor = PosePredictor.from_checkpoint(ckpt)
    args = example_inputs(2, predictor.num_points, predictor.crop_size, 3)
    R, t, _ = program.module()(*args)
    R_ref, t_ref, _ = predictor.runner(*(a.numpy() for a in args))
    assert max(pose_parity(R, t, R_ref, t_ref)) < 1e-4
    bad = subprocess.run(
        [sys.executable, "-m", "dttd.export", f"ckpt_path={ckpt}", "format=tflite"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1 and "format='tflite': one of onnx, export" in bad.stderr
    missing = subprocess.run(
        [sys.executable, "-m", "dttd.export", f"ckpt_path={tmp_path / 'none.ckpt'}"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert missing.returncode == 1 and "no such checkpoint file" in missing.stderr


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [("model=m8p4", "+gff=true"), ("model=densefusion",)])
def test_onnx_export_matches_torch_eager_at_the_paper_preset(overrides, tmp_path):
    """The paper's widths (N = 1000 points, 160-px crops), random weights: the export's own
    check (onnxruntime against eager on 3 objects) and a second batch here."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from dttd.inference.export import export_onnx
    from dttd.models import full_model_config

    cfg = compose_config(["experiment=paper", *overrides], tmp_path / "cfg", tmp_path / "data")
    model_cfg = full_model_config(OmegaConf.to_container(cfg.model, resolve=True))
    net = instantiate(model_cfg, num_classes=21, _convert_="all").eval()
    N, S = int(cfg.data.num_points), int(cfg.data.crop_size)
    settings = {"num_points": N, "crop_size": S, "min_valid_pixels": 50, "seed": 0,
                "class_names": {k: f"object {k}" for k in range(21)}}  # fmt: skip
    result = export_onnx(net, settings, tmp_path / "paper.onnx")
    assert result["rotation_deg"] <= 0.01 and result["translation_m"] <= 1e-4
    runner, _ = onnx_runner(tmp_path / "paper.onnx")
    args = example_inputs(2, N, S, 21, seed=7)
    import torch

    from dttd.inference.export import PoseGraph

    with torch.no_grad():
        R_ref, t_ref, _ = PoseGraph(net)(*args)
    R, t, _ = runner(*(a.numpy() for a in args))
    rot, trans = pose_parity(R, t, R_ref, t_ref)
    assert rot <= 0.01 and trans <= 1e-4, (rot, trans)
