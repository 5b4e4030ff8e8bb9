"""The BOP reader on a tree written without the project's code (bop_fixtures.py): what it reads,
in which units, what it leaves out and counts; ``data=bop`` through Hydra, a tiny train and an
evaluation on it."""

from __future__ import annotations

import csv
import importlib.util
import inspect
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from dttd.data import DatasetError, validate_sample
from dttd.data.bop import BOPDataset, parse_frame
from dttd.data.datamodule import DTTDDataModule
from dttd.geometry import quaternion_to_matrix

from ..compose import compose_config


def _load_fixtures():
    name = "dttd_bop_fixtures"
    if name not in sys.modules:  # --import-mode=importlib: no sibling imports
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).with_name("bop_fixtures.py")
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


bf = _load_fixtures()
SMALL = {"num_points": 64, "crop_size": 32, "num_model_points": 50, "min_valid_pixels": 10,
         "index_cache": False}  # fmt: skip


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """(root, the images written) of the independent tree, shared read-only by this module."""
    root = tmp_path_factory.mktemp("bop")
    return root, bf.write_bop_tree(root)


def _copy(written, tmp_path) -> Path:
    root = tmp_path / "bop"
    shutil.copytree(written[0], root, ignore=shutil.ignore_patterns(".dttd_cache"))
    return root


def _annotation(images, frame: str, gt_index: int):
    split, scene_id, im_id = parse_frame(frame)
    image = next(i for i in images if (i.split, i.scene_id, i.im_id) == (split, scene_id, im_id))
    return image, image.annotations[gt_index]


def test_reads_instances_cameras_poses_depth_and_masks_in_metres(written):
    root, images = written
    ds = BOPDataset(root, "test", **SMALL)
    # every annotation but object 5 of image 3, which is out of view (visib_fract 0)
    assert len(ds) == 7 and ds.skipped == {"not_visible": 1}
    assert ds.num_classes == 5
    assert ds.class_names == {0: "obj_000001", 1: "obj_000002", 4: "obj_000005"}
    for index, rec in enumerate(ds.records):
        image, ann = _annotation(images, rec.frame, rec.extra["gt_index"])
        assert rec.obj_id == ann.obj_id - 1
        np.testing.assert_allclose(rec.K, image.K)
        np.testing.assert_allclose(rec.R, ann.R, atol=1e-12)
        np.testing.assert_allclose(rec.t, ann.t_m, atol=1e-9)  # mm in the file, metres here
        crop = ds.crop(index)
        r0, r1, c0, c1 = crop.box
        np.testing.assert_array_equal(crop.mask, ann.mask_visib[r0:r1, c0:c1])
        # depth_scale 0.1 (units of 0.1 mm): metres to within the 0.05 mm rounding
        np.testing.assert_allclose(crop.depth_m, image.depth_m[r0:r1, c0:c1], atol=5.1e-5)
        np.testing.assert_allclose(ds.frame_depth(rec.frame), image.depth_m, atol=5.1e-5)
        sample = ds[index]
        validate_sample(sample)
        R, t = sample["R"].double(), sample["t"].double()
        on_object = (sample["points"].double() - t) @ R  # camera -> object frame
        assert bf.on_surface_residual(on_object.numpy(), ann.obj_id).max() < 1e-3


def test_models_points_symmetries_in_metres(written):
    root, _ = written
    ds = BOPDataset(root, "train", **SMALL)
    assert len(ds) == 9 and ds.skipped == {}
    for cls, points in ds.eval_model_points.items():
        extent = points.abs().max(dim=0).values.double().numpy()
        np.testing.assert_allclose(extent, bf.axes_m(cls + 1), rtol=1e-6)  # PLY in mm
    info = ds.object_info
    assert info[0].diameter == pytest.approx(2 * bf.axes_m(1).max())
    (turn,) = info[1].appearance.discrete_matrices()
    np.testing.assert_allclose(turn[:3, 3], [0.01, 0, 0])  # 10 mm in models_info.json
    (revolution,) = info[4].appearance.continuous
    assert revolution.axis == (0, 0, 1) and revolution.offset == pytest.approx((0, 0, 0.005))
    assert ds.symmetric_classes == [1, 4]  # the objects with symmetries


def test_a_rounded_half_turn_is_read_as_an_exact_one(written, tmp_path):
    """LM's eggbox as BOP lists it: a half turn 0.2 deg short with 0.08 mm along its axis, whose
    powers never return to the identity; read as the exact half turn about the same axis."""
    from dttd.symmetry import Symmetries, SymmetryError, symmetry_transforms

    eggbox = [-0.999964, -0.00333777, -0.0077452, 0.232611, 0.00321462, -0.999869, 0.0158593,
              0.694388, -0.00779697, 0.0158338, 0.999844, -0.0792063, 0, 0, 0, 1]  # fmt: skip
    listed = np.array(eggbox).reshape(4, 4)
    listed[:3, 3] /= 1000.0
    with pytest.raises(SymmetryError):
        symmetry_transforms(Symmetries.of([listed]), steps=1)  # as listed: no finite set
    root = _copy(written, tmp_path)
    info_file = root / "models/models_info.json"
    info = json.loads(info_file.read_text())
    info["2"]["symmetries_discrete"] = [eggbox]
    info_file.write_text(json.dumps(info))
    sym = BOPDataset(root, "train", **SMALL).object_info[1].appearance
    identity, half_turn = symmetry_transforms(sym, steps=1)
    np.testing.assert_allclose(half_turn @ half_turn, identity, atol=1e-12)
    np.testing.assert_allclose(half_turn, listed, atol=5e-3)  # within the file's rounding


def test_targets_keep_the_most_visible_instances(written):
    root, _ = written
    ds = BOPDataset(root, "test", targets_file="auto", **SMALL)
    assert ds.targets_path == root / "test_targets_bop19.json"
    assert len(ds) == 6 and ds.skipped == {"not_a_target": 2} and ds.lost_detections == 0
    in_image_7 = [(r.obj_id, r.extra["gt_index"]) for r in ds.records
                  if r.frame == "test/000001/000007"]  # fmt: skip
    # object 1 twice in the file, asked for once: the second, more visible one
    assert in_image_7 == [(0, 1), (1, 2)]
    assert len(BOPDataset(root, "test", targets_file="none", **SMALL)) == 7


def test_a_target_without_valid_pixels_stays_as_a_failure(written, tmp_path):
    root = _copy(written, tmp_path)
    depth_file = root / "test/000002/depth/000000.png"
    cv2.imwrite(str(depth_file), np.zeros(bf.SHAPE, np.uint16))  # a depth dropout
    ds = BOPDataset(root, "test", targets_file="auto", **SMALL)
    assert len(ds) == 6 and ds.lost_detections == 2
    lost = [ds[i] for i, r in enumerate(ds.records) if r.frame == "test/000002/000000"]
    assert [bool(s["valid"]) for s in lost] == [False, False]
    without = BOPDataset(root, "test", **SMALL)  # no targets: left out, and counted
    assert without.skipped == {"not_visible": 1, "too_few_valid_pixels": 2}


def test_without_scene_gt_info_the_masks_decide(written, tmp_path):
    root = _copy(written, tmp_path)
    for info in root.glob("test/*/scene_gt_info.json"):
        info.unlink()
    reference = BOPDataset(written[0], "test", targets_file="auto", **SMALL)
    ds = BOPDataset(root, "test", targets_file="auto", **SMALL)
    assert [(r.frame, r.extra["gt_index"]) for r in ds.records] == [
        (r.frame, r.extra["gt_index"]) for r in reference.records
    ]
    assert BOPDataset(root, "test", **SMALL).skipped == {"not_visible": 1}


def test_gray_images_are_read_as_three_equal_channels(written, tmp_path):
    root = _copy(written, tmp_path)
    scene = root / "test/000002"
    colour = cv2.imread(str(scene / "rgb/000000.png"))
    (scene / "gray").mkdir()
    cv2.imwrite(str(scene / "gray/000000.tif"), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))
    shutil.rmtree(scene / "rgb")
    ds = BOPDataset(root, "test", **SMALL)
    index = next(i for i, r in enumerate(ds.records) if r.frame == "test/000002/000000")
    rgb = ds.crop(index).rgb
    assert rgb.shape[2] == 3 and np.array_equal(rgb[..., 0], rgb[..., 2])


def test_data_bop_config_builds_the_datamodule(written, tmp_path, monkeypatch):
    root, _ = written
    monkeypatch.setenv("BOP_ROOT", str(root))
    cfg = compose_config(["data=bop", "data.train_split=train"], tmp_path / "run", tmp_path)
    params = inspect.signature(DTTDDataModule.__init__).parameters
    assert set(cfg.data) - {"_target_"} == set(params) - {"self"}
    with_small = {**{k: cfg.data[k] for k in cfg.data}, **SMALL, "val_size": 1}
    dm = instantiate(with_small)
    assert dm.source == "bop" and dm.root == root
    dm.setup()
    assert len(dm.train_dataset) == 9 and len(dm.test_dataset) == 6  # the targets
    assert {dm.val_dataset[i]["frame"] for i in range(len(dm.val_dataset))} <= {
        r.frame for r in dm.test_dataset.records
    }
    assert dm.num_classes == 5 and dm.symmetric_classes == [1, 4]
    batch = next(iter(dm.train_dataloader()))  # batch_size 16 > 9 instances
    assert batch["points"].shape == (9, 64, 3) and batch["rgb"].shape == (9, 3, 32, 32)


def test_datamodule_names_a_wrong_root_split_or_option(written, tmp_path):
    dm = DTTDDataModule("bop", root=written[0], **SMALL)  # train_pbr: not in this tree
    with pytest.raises(DatasetError, match=r"train_pbr: train split directory is missing"):
        dm.setup("fit")
    with pytest.raises(DatasetError, match=r"\(not set\).*BOP_ROOT"):
        DTTDDataModule("bop")
    with pytest.raises(DatasetError, match=r"not a bop tree: it has no models/ directory"):
        DTTDDataModule("bop", root=tmp_path)
    with pytest.raises(ValueError, match="targets_file is only read by source=bop"):
        DTTDDataModule("dttd_mobile", root=tmp_path, targets_file="auto")


#: The tiny preset sets data.synthetic (its generator sizes): a real source takes none.
BOP_DATA = ("data=bop", "data.synthetic=null", "data.train_split=train", "data.min_valid_pixels=10")
BOP_RUN = ("experiment=tiny", "logger=none", "callbacks.progress_bar.refresh_rate=0", *BOP_DATA)
BOP_EVAL = ("experiment=tiny", "logger=none", *BOP_DATA)


def test_trains_and_tests_on_a_bop_tree(written, tmp_path):
    from dttd.jobs.run import train

    root, _ = written
    cfg = compose_config([*BOP_RUN, f"data.root={root}", "debug=fast"], tmp_path / "run", tmp_path)
    summary = train(cfg)
    assert torch.isfinite(torch.tensor(summary["metrics"]["train/loss_step"]))
    assert summary["test"]["results"]["all"]["count"] > 0
    assert 0.0 <= summary["metrics"]["test/add_auc"] <= 100.0


def test_evaluates_a_checkpoint_on_the_bop_test_targets(written, tmp_path):
    from dttd.jobs.run import evaluate, train

    root, _ = written
    run = train(compose_config([*BOP_RUN, f"data.root={root}"], tmp_path / "run", tmp_path))
    overrides = [*BOP_EVAL, f"data.root={root}", f"ckpt_path={run['best_ckpt']}"]
    ev = evaluate(compose_config(overrides, tmp_path / "ev", tmp_path, name="eval"), [])
    assert ev["test"]["results"]["all"]["count"] == 6  # every target of the test split
    with open(tmp_path / "ev" / "test" / "per_instance.csv") as f:
        frames = [row["frame"] for row in csv.DictReader(f)]
    assert sorted(frames) == sorted(r.frame for r in BOPDataset(root, "test", targets_file="auto",
                                                                **SMALL).records)  # fmt: skip
    assert ev["metrics"]["test/add_auc"] == pytest.approx(run["metrics"]["test/add_auc"])


def test_index_cache_follows_an_edited_scene(written, tmp_path):
    root = _copy(written, tmp_path)
    options = {**SMALL, "index_cache": True}
    assert len(BOPDataset(root, "test", **options)) == 7
    info_file = root / "test/000002/scene_gt_info.json"
    info = json.loads(info_file.read_text())
    info["0"][1]["px_count_visib"] = 0  # the same annotations, one now hidden
    info_file.write_text(json.dumps(info))
    edited = BOPDataset(root, "test", **options)
    assert len(edited) == 6 and edited.skipped == {"not_visible": 2}


def test_reported_ar_mssd_equals_the_toolkit_definitions_on_the_independent_tree(written, tmp_path):
    """Poses near the ground truth (errors spread over the thresholds) on the independently
    written tree, through the test stage's path (cameras and depth from the dataset,
    PoseMetrics, the results file); the file is scored against the tree's own JSON files by
    ``tools/score_bop_csv.py``, which shares no code with the platform."""
    from dttd.lit.bop import BopExport, FrameSource, frame_inputs
    from dttd.metrics import PoseMetrics

    tools = Path(__file__).resolve().parents[2] / "tools"
    spec = importlib.util.spec_from_file_location(
        "score_bop_csv_for_bop", tools / "score_bop_csv.py"
    )
    assert spec is not None and spec.loader is not None
    scorer = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = scorer  # its dataclasses look their module up there
    spec.loader.exec_module(scorer)
    root, _ = written
    ds = BOPDataset(root, "test", targets_file="auto", **SMALL)  # the tree's targets file
    recs = list(ds.records)
    valid = torch.tensor([bool(r.valid) for r in recs])
    n = len(recs)
    g = torch.Generator().manual_seed(1)
    R_gt = torch.tensor(np.array([r.R for r in recs]), dtype=torch.float64)
    t_gt = torch.tensor(np.array([r.t for r in recs]), dtype=torch.float64)
    scale = torch.linspace(0.0, 0.03, n, dtype=torch.float64)[:, None]
    w = torch.randn(n, 3, generator=g, dtype=torch.float64) * scale * 5.0  # axis * angle (rad)
    turn = quaternion_to_matrix(torch.cat([torch.ones(n, 1, dtype=torch.float64), w / 2], 1))
    R_pred = (turn @ R_gt).float()  # about |w| off, in a random direction
    t_pred = (t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * scale).float()
    R_pred[~valid], t_pred[~valid] = float("nan"), float("nan")  # no estimate: no CSV row
    batch = {"frame": [r.frame for r in recs], "obj_id": torch.tensor([r.obj_id for r in recs]),
             "R": R_gt.float(), "t": t_gt.float(), "valid": valid}  # fmt: skip
    metric = PoseMetrics(ds.eval_model_points, class_names=ds.class_names,
                         object_info=ds.object_info)  # fmt: skip
    camera = frame_inputs(FrameSource(ds), batch, {"test": (R_pred, t_pred)}, {}, metric)["test"]
    metric.update(R_pred, t_pred, batch["R"], batch["t"], batch["obj_id"], valid=valid, **camera)
    reported = metric.compute()["all"]
    assert 0 < reported["mssd_ar"] < 100
    poses = torch.cat([R_pred.reshape(n, 9), t_pred], 1)
    export = BopExport("dttdnet-m2p1_bop-test.csv", batch["frame"], batch["obj_id"].tolist(),
                       poses, [(None, 1.0, 0.01, True)] * n)  # fmt: skip
    paths = export.write(tmp_path / "run")
    scores = scorer.score(paths["bop_results"], root, split="test",
                          targets_file=root / "test_targets_bop19.json")  # fmt: skip
    assert scores["targets"] == n and scores["estimates"] == int(valid.sum())
    assert scores["ar_mssd"] == pytest.approx(reported["mssd_ar"], abs=1e-9)
