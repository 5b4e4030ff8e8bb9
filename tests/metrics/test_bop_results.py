"""The BOP 2019 results file the test stage writes: its format (read back as bop_toolkit reads
it), its name, the scene / image ids, and the AR MSSD and AR MSPD the platform reports against
the same figures recomputed from the file and the dataset's own files by
``tools/score_bop_csv.py`` (no platform code), on poses near the ground truth and on a real
tiny run."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dttd.data.dttd_mobile import DTTDMobileDataset
from dttd.data.synthetic import SyntheticConfig, generate_dataset
from dttd.geometry import random_rotation
from dttd.lit.bop import (
    BOP_HEADER,
    BopExport,
    BopRow,
    FrameSource,
    bop_frame_ids,
    frame_inputs,
    method_name,
    result_filename,
    results_name,
    write_bop_results,
)
from dttd.metrics import PoseMetrics

REPO = Path(__file__).resolve().parents[2]
TOOLS = REPO / "tools"
sys.path.insert(0, str(TOOLS))
import score_bop_csv  # noqa: E402  (a script of tools/, imported as the tests of tools do)

sys.path.remove(str(TOOLS))


def read_bop_results(path: Path) -> list[dict]:
    """The toolkit's reader (``inout.load_bop_results``), written out: the header line, then
    seven comma-separated fields; R nine floats (row-major), t three (mm)."""
    out = []
    with open(path) as f:
        for n, line in enumerate(f, start=1):
            if n == 1:
                assert line.rstrip("\n") == BOP_HEADER
                continue
            fields = line.rstrip("\n").split(",")
            assert len(fields) == 7, line
            R = np.array(list(map(float, fields[4].split())), np.float64).reshape(3, 3)
            t = np.array(list(map(float, fields[5].split())), np.float64).reshape(3, 1)
            out.append({"scene_id": int(fields[0]), "im_id": int(fields[1]),
                        "obj_id": int(fields[2]), "score": float(fields[3]), "R": R, "t": t,
                        "time": float(fields[6])})  # fmt: skip
    return out


# --------------------------------------------------------------------------------------------
# Format, names, ids
# --------------------------------------------------------------------------------------------
def test_results_file_reads_back_as_the_toolkit_reads_it(tmp_path):
    g = torch.Generator().manual_seed(0)
    R = random_rotation(3, generator=g).double()  # float32 values, as the poses are
    rows = [BopRow(48, i, i + 1, 0.25 * i, tuple(R[i].reshape(-1).tolist()),
                   (1.5 + i, -20.25, 700.125), 0.031) for i in range(3)]  # fmt: skip
    path = write_bop_results(tmp_path / "m_d-test.csv", rows)
    text = path.read_text()
    assert text.splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    assert len(text.splitlines()) == 4
    back = read_bop_results(path)
    for row, b in zip(rows, back, strict=True):
        assert (b["scene_id"], b["im_id"], b["obj_id"]) == (row.scene_id, row.im_id, row.obj_id)
        np.testing.assert_array_equal(b["R"].reshape(-1), row.R)  # exact: floats as Python writes
        np.testing.assert_array_equal(b["t"].reshape(-1), row.t_mm)
        assert b["score"] == row.score and b["time"] == row.time
    with pytest.raises(ValueError, match="9 and t with 3"):
        write_bop_results(tmp_path / "x.csv", [BopRow(0, 0, 1, 1.0, (1.0,) * 8, (0.0,) * 3, 1.0)])
    with pytest.raises(ValueError, match="finite"):
        write_bop_results(tmp_path / "x.csv", [BopRow(0, 0, 1, 1.0, (math.nan,) * 9, (0,) * 3, 1)])


def _parse_result_filename(name: str) -> tuple[str, str, str, str | None]:
    """bop_toolkit ``inout.parse_result_filename``: method _ dataset - split [- split type]."""
    info = name.removesuffix(".csv").split("_")
    assert len(info) == 2, name
    dataset_info = info[1].split("-")
    return info[0], dataset_info[0], dataset_info[1], (dataset_info[2:] or [None])[0]


def test_file_names_parse_as_bop_parses_them():
    name = result_filename("DTTDNet-m2p1", "synthetic", "test")
    assert name == "dttdnet-m2p1_synthetic-test.csv"
    assert _parse_result_filename(name) == ("dttdnet-m2p1", "synthetic", "test", None)
    odd = result_filename("My_Net+GFF", "dttd_mobile", "test", "low_noise")
    assert odd == "my-net-gff_dttdmobile-test-lownoise.csv"
    assert _parse_result_filename(odd) == ("my-net-gff", "dttdmobile", "test", "lownoise")
    dttdnet = {"_target_": "dttd.models.dttdnet.DTTDNet", "modality_layers": 2,
               "pointwise_layers": 1, "gff": True}  # fmt: skip
    assert method_name(dttdnet) == "dttdnet-m2p1-gff"
    assert method_name({"_target_": "dttd.models.densefusion.DenseFusion"}) == "densefusion"

    class Module:  # what results_name reads of a data module
        def __init__(self, source, root=None, test="test"):
            self.source, self.root, self.splits = source, root, {"test": test}

    assert results_name(dttdnet, Module("ycb_video"), None) == "dttdnet-m2p1-gff_ycbv-test.csv"
    bop = Module("bop", Path("/data/bop/lmo"), "test_primesense")
    assert results_name(dttdnet, bop, None) == "dttdnet-m2p1-gff_lmo-test-primesense.csv"
    assert results_name(dttdnet, Module("synthetic"), "low_noise").endswith("-test-lownoise.csv")
    with pytest.raises(ValueError, match="no letter or digit"):
        result_filename("___", "synthetic", "test")


def test_scene_and_image_ids_of_every_frame_naming():
    frames = ["synthetic_test/data/00000", "synthetic_test/data/00007"]
    assert bop_frame_ids(frames) == ({frames[0]: (0, 0), frames[1]: (0, 7)}, "parsed")
    dttd = ["scene38/data/00001", "scene40/data/00001"]  # DTTD-Mobile
    assert bop_frame_ids(dttd)[0] == {dttd[0]: (38, 1), dttd[1]: (40, 1)}
    ycb = ["data/0048/000001", "data/0059/000100"]  # YCB-Video
    assert bop_frame_ids(ycb)[0] == {ycb[0]: (48, 1), ycb[1]: (59, 100)}
    bop = ["test/000048/000001"]  # the BOP source's frame ids give BOP's own
    assert bop_frame_ids(bop)[0] == {bop[0]: (48, 1)}
    # two scenes with one number, or an image that is no number: the set is enumerated
    clash = ["a1/data/00001", "b1/data/00001", "b1/data/00002"]
    assert bop_frame_ids(clash) == (
        {clash[0]: (1, 0), clash[1]: (2, 0), clash[2]: (2, 1)},
        "enumerated",
    )
    assert bop_frame_ids(["s/x/img_a", "s/x/img_b"])[1] == "enumerated"
    # ids the samples carry win, per instance (repeats of a frame allowed)
    carried = bop_frame_ids(["f", "f", "g"], [(3, 9), (3, 9), (3, 10)])
    assert carried == ({"f": (3, 9), "g": (3, 10)}, "sample")
    with pytest.raises(ValueError, match="some samples"):
        bop_frame_ids(["f", "g"], [(3, 9), None])
    with pytest.raises(ValueError, match="two id pairs"):
        bop_frame_ids(["f", "f"], [(3, 9), (3, 8)])
    with pytest.raises(ValueError, match="same ids"):
        bop_frame_ids(["f", "g"], [(3, 9), (3, 9)])


def test_export_sums_the_time_per_image_and_leaves_out_instances_without_a_pose():
    poses = torch.zeros(4, 12)
    poses[:, [0, 4, 8]] = 1.0
    poses[:, 9:] = torch.tensor([0.01, -0.02, 0.7])
    poses[3, 0] = math.nan  # a failed prediction: no estimate
    frames = ["s/data/00001", "s/data/00001", "s/data/00002", "s/data/00002"]
    instances = [(None, 0.9, 0.01, True), (None, 0.8, 0.01, True), (None, 0.7, 0.02, False),
                 (None, math.nan, 0.02, True)]  # fmt: skip
    rows, ids, rule = BopExport("x.csv", frames, [0, 4, 9, 2], poses, instances).rows()
    assert rule == "parsed" and ids == {"s/data/00001": (0, 1), "s/data/00002": (0, 2)}
    assert [(r.scene_id, r.im_id, r.obj_id) for r in rows] == [(0, 1, 1), (0, 1, 5)]
    assert [r.time for r in rows] == [pytest.approx(0.02)] * 2  # both instances of image 1
    assert rows[0].t_mm == pytest.approx((10.0, -20.0, 700.0))
    with pytest.raises(ValueError, match="4 frames"):
        BopExport("x.csv", frames, [0, 4, 9], poses, instances).rows()


# --------------------------------------------------------------------------------------------
# Independent scoring
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    """A small synthetic dataset (DTTD-Mobile layout): a box, a bottle (a half-turn appearance
    symmetry) and a pear (a continuous one)."""
    root = tmp_path_factory.mktemp("bop_synthetic")
    cfg = SyntheticConfig(num_train_frames=0, num_val_frames=0, num_test_frames=4, width=128,
                          height=96, objects_per_frame=(2, 3), object_ids=(1, 8, 15),
                          num_cad_points=300)  # fmt: skip
    return generate_dataset(root, cfg, workers=1, progress=False)


def _write_ply(path: Path, points_mm: np.ndarray) -> None:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(points_mm)}",
             "property double x", "property double y", "property double z", "end_header"]  # fmt: skip
    lines += [" ".join(repr(float(v)) for v in p) for p in points_mm]
    path.write_text("\n".join(lines) + "\n")


def export_ground_truth(root: Path, out: Path, instances: list[tuple[str, int]],
                        frame_ids: dict[str, list[int]]) -> Path:  # fmt: skip
    """The ground truth of ``instances`` ((frame, 0-based class)) in BOP's layout, read from the
    synthetic dataset's files directly (meta JSON, points.xyz, models_info.json)."""
    names = dict(
        line.split(",") for line in (root / "config/objectids.csv").read_text().split()[1:]
    )
    models = out / "models_eval"
    models.mkdir(parents=True)
    info = json.loads((root / "objects/models_info.json").read_text())
    (models / "models_info.json").write_text(json.dumps(info))
    for obj, name in names.items():
        pts = np.loadtxt(root / "objects" / name / "points.xyz")
        _write_ply(models / f"obj_{int(obj):06d}.ply", pts * 1000.0)
    scenes: dict[int, tuple[dict, dict]] = {}
    for frame, cls in instances:
        meta = json.loads((root / "data" / f"{frame}_meta.json").read_text())
        scene_id, im_id = frame_ids[frame]
        gt, cam = scenes.setdefault(scene_id, ({}, {}))
        T = np.asarray(meta["object_poses"][str(cls + 1)])
        gt.setdefault(str(im_id), []).append({"obj_id": cls + 1,
                                              "cam_R_m2c": T[:3, :3].reshape(-1).tolist(),
                                              "cam_t_m2c": (T[:3, 3] * 1000.0).tolist()})  # fmt: skip
        cam[str(im_id)] = {"cam_K": np.asarray(meta["intrinsic"]).reshape(-1).tolist(),
                           "depth_scale": 1.0}  # fmt: skip
    for scene_id, (gt, cam) in scenes.items():
        scene_dir = out / "test" / f"{scene_id:06d}"
        scene_dir.mkdir(parents=True)
        (scene_dir / "scene_gt.json").write_text(json.dumps(gt))
        (scene_dir / "scene_camera.json").write_text(json.dumps(cam))
    return out


def test_reported_ar_mssd_and_ar_mspd_equal_the_independent_scores(tiny_root, tmp_path):
    """Poses near the ground truth (errors spread over the thresholds) through the test stage's
    path: cameras and depth from the dataset, PoseMetrics, the results file."""
    ds = DTTDMobileDataset(tiny_root, "config/test_data_list.txt", num_points=16, crop_size=16,
                           num_model_points=16, index_cache=False)  # fmt: skip
    recs = ds.records
    n = len(recs)
    assert n >= 6
    g = torch.Generator().manual_seed(0)
    R_gt = torch.tensor([r.R for r in recs], dtype=torch.float64)
    t_gt = torch.tensor([r.t for r in recs], dtype=torch.float64)
    scale = torch.linspace(0.0, 0.05, n, dtype=torch.float64)[:, None]  # 0 .. 5 cm, ~0 .. 25 deg
    w = torch.randn(n, 3, generator=g, dtype=torch.float64) * scale * 5.0  # axis * angle (rad)
    zero = torch.zeros(n, dtype=torch.float64)
    skew = torch.stack([zero, -w[:, 2], w[:, 1], w[:, 2], zero, -w[:, 0], -w[:, 1], w[:, 0],
                        zero], 1).reshape(n, 3, 3)  # fmt: skip
    R_pred = (torch.linalg.matrix_exp(skew) @ R_gt).float()
    t_pred = (t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * scale).float()
    batch = {"frame": [r.frame for r in recs], "obj_id": torch.tensor([r.obj_id for r in recs]),
             "R": R_gt.float(), "t": t_gt.float()}  # fmt: skip
    metric = PoseMetrics(ds.eval_model_points, class_names=ds.class_names,
                         object_info=ds.object_info)  # fmt: skip
    camera = frame_inputs(FrameSource(ds), batch, {"test": (R_pred, t_pred)}, {}, metric)["test"]
    metric.update(R_pred, t_pred, batch["R"], batch["t"], batch["obj_id"], **camera)
    reported = metric.compute()["all"]
    assert 0 < reported["mssd_ar"] < 100 and 0 < reported["mspd_ar"] < 100
    poses = torch.cat([R_pred.reshape(n, 9), t_pred], 1)
    instances = [(None, 1.0, 0.01, True)] * n
    export = BopExport("dttdnet-m2p1_synthetic-test.csv", batch["frame"], batch["obj_id"].tolist(),
                       poses, instances)  # fmt: skip
    paths = export.write(tmp_path / "run")
    frame_ids = json.loads(paths["bop_frame_ids"].read_text())["frames"]
    assert all(v[0] == 0 for v in frame_ids.values())  # synthetic_test/data/NNNNN: scene 0
    gt = export_ground_truth(tiny_root, tmp_path / "gt", [(r.frame, r.obj_id) for r in recs],
                             frame_ids)  # fmt: skip
    proc = subprocess.run(
        [sys.executable, str(TOOLS / "score_bop_csv.py"), str(paths["bop_results"]),
         "--dataset", str(gt), "--image-width", "128", "--json"],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    scores = json.loads(proc.stdout)
    assert scores["targets"] == scores["estimates"] == n
    assert scores["ar_mssd"] == pytest.approx(reported["mssd_ar"], abs=1e-9)
    assert scores["ar_mspd"] == pytest.approx(reported["mspd_ar"], abs=1e-9)
    assert scores["time_per_image"] > 0


def test_the_scorer_names_ids_the_dataset_lacks(tiny_root, tmp_path):
    recs = DTTDMobileDataset(tiny_root, "config/test_data_list.txt", num_points=16, crop_size=16,
                             num_model_points=16, index_cache=False).records  # fmt: skip
    frame_ids = {r.frame: [0, int(r.frame.rsplit("/", 1)[1])] for r in recs}
    gt = export_ground_truth(tiny_root, tmp_path / "gt", [(r.frame, r.obj_id) for r in recs],
                             frame_ids)  # fmt: skip
    pose = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    first = recs[0]
    sid, iid = frame_ids[first.frame]
    cases = {
        "image 999 is not": BopRow(sid, 999, first.obj_id + 1, 1.0, pose, (0, 0, 700), 0.1),
        "scene 7 image": BopRow(7, iid, first.obj_id + 1, 1.0, pose, (0, 0, 700), 0.1),
        "object 3 is not in": BopRow(sid, iid, 3, 1.0, pose, (0, 0, 700), 0.1),
    }
    for message, row in cases.items():
        path = write_bop_results(tmp_path / "bad.csv", [row])
        with pytest.raises(score_bop_csv.ScoringError, match=message):
            score_bop_csv.score(path, gt, image_width=128)
    broken = tmp_path / "broken.csv"
    broken.write_text(BOP_HEADER + "\n0,1,1,1.0,1 0 0 0 1 0 0 0,0 0 700,0.1\n")
    with pytest.raises(score_bop_csv.ScoringError, match="R needs 9 numbers"):
        score_bop_csv.score(broken, gt, image_width=128)
    assert score_bop_csv.main([str(broken), "--dataset", str(gt)]) == 2


def test_a_tiny_run_writes_results_files_that_score_as_reported(tmp_path):
    """``src/train.py``'s test stage (the tiny preset): a results file per test set, and the
    independent AR MSSD / AR MSPD of the main set equal to its metrics.json."""
    from hydra.utils import instantiate

    from dttd.jobs.run import train

    from ..compose import compose_config

    out = tmp_path / "run"
    cfg = compose_config(["experiment=tiny", "logger=none", "trainer.max_epochs=1"], out,
                         tmp_path / "data")  # fmt: skip
    train(cfg)
    root = instantiate(cfg.data).synthetic_root()  # the main split's dataset
    main = sorted((out / "test" / "bop").glob("*.csv"))
    extra = sorted((out / "test_low_noise" / "bop").glob("*.csv"))
    assert [p.name for p in main] == ["dttdnet-m8p4_synthetic-test.csv"]
    assert [p.name for p in extra] == ["dttdnet-m8p4_synthetic-test-lownoise.csv"]
    metrics = json.loads((out / "test" / "metrics.json").read_text())
    rows = read_bop_results(main[0])
    assert len(rows) == metrics["all"]["count"]
    for key in ("mspd_ar", "vsd_ar", "bop_ar"):
        assert metrics["all"][key] is not None and metrics["baseline"]["all"][key] is not None
    frame_ids = json.loads((out / "test" / "bop" / "frame_ids.json").read_text())["frames"]
    with open(out / "test" / "per_instance.csv") as f:
        instances = [(r["frame"], int(r["obj_id"])) for r in csv.DictReader(f)]
    gt = export_ground_truth(root, tmp_path / "gt", instances, frame_ids)
    scores = score_bop_csv.score(main[0], gt, image_width=128)
    assert scores["ar_mssd"] == pytest.approx(metrics["all"]["mssd_ar"], abs=1e-9)
    assert scores["ar_mspd"] == pytest.approx(metrics["all"]["mspd_ar"], abs=1e-9)
