"""The CLI forms work exactly as written (subprocesses, tiny settings)."""

from __future__ import annotations

import csv
import json
import time

import pytest
import torch

from .conftest import main_dataset_root


def _metrics(run_dir):
    return json.loads((run_dir / "test" / "metrics.json").read_text())


@pytest.mark.parametrize(
    ("forms", "gff"),
    [
        (("model=m8p4", "+gff=true"), True),
        # The other two forms take the same path through Hydra (the slow suite runs them).
        pytest.param(("++gff=true",), True, marks=pytest.mark.slow),
        pytest.param(("+gff=false",), False, marks=pytest.mark.slow),
    ],
)
def test_gff_cli_forms(tiny_cli, forms, gff):
    proc, run_dir = tiny_cli("train.py", "debug=fast", *forms)
    assert "Preset: tiny" in proc.stdout
    saved = (run_dir / ".hydra" / "config.yaml").read_text()
    assert f"gff: {str(gff).lower()}" in saved
    assert _metrics(run_dir)["run"]["net"]["gff"] is gff


@pytest.mark.slow
def test_paper_preset_composes_on_the_cli(run_script):
    proc = run_script("train.py", "experiment=paper", "--cfg", "job", timeout=120)
    assert "preset: paper" in proc.stdout and "num_points: 1000" in proc.stdout
    assert "source: dttd_mobile" in proc.stdout and "d_rgb: 256" in proc.stdout


@pytest.mark.slow
def test_unknown_key_fails_before_any_work(tiny_cli):
    with pytest.raises(AssertionError, match=r"did you mean 'modality_layers'"):
        tiny_cli("train.py", "+model.modality_layer=3")


def test_csv_logger_then_eval_from_checkpoint(tiny_cli):
    proc, run_dir = tiny_cli("train.py", "logger=csv", "model=m2p1", "+gff=true")
    rows = list(csv.DictReader(open(run_dir / "csv" / "metrics.csv")))
    assert any(r.get("train/loss_step") for r in rows) and any(r.get("val/add_auc") for r in rows)
    assert "outputs" in proc.stdout and "baseline" in proc.stdout  # the end-of-run summary
    trained = _metrics(run_dir)

    ckpt = run_dir / "checkpoints" / "best.ckpt"
    _, eval_dir = tiny_cli("eval.py", f"ckpt_path={ckpt}")
    evaluated = _metrics(eval_dir)
    assert evaluated["run"]["net"] == trained["run"]["net"]  # the run's own config, m2p1+GFF
    assert evaluated["all"] == trained["all"]
    assert evaluated["baseline"]["all"] == trained["baseline"]["all"]

    with pytest.raises(AssertionError, match=r"trained as m2p1\+GFF"):
        tiny_cli("eval.py", f"ckpt_path={ckpt}", "model=m8p4")


@pytest.mark.slow  # tests/reliability/test_wandb_offline.py covers it in the default suite
def test_wandb_offline_needs_no_network_and_does_not_hang(tiny_cli):
    # An unreachable server: an offline run must never try it.
    env = {"WANDB_BASE_URL": "http://127.0.0.1:9", "WANDB_API_KEY": "", "WANDB_MODE": ""}
    start = time.monotonic()
    _, run_dir = tiny_cli("train.py", "logger=wandb", "debug=fast", env=env, timeout=180)
    assert time.monotonic() - start < 180
    runs = list((run_dir / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, list((run_dir / "wandb").iterdir())
    (record,) = runs[0].glob("run-*.wandb")
    logged = record.read_bytes()  # the offline run's records, to be uploaded by `wandb sync`
    assert b"modality_layers" in logged and b"${" not in logged  # resolved hyperparameters
    assert b"test/add_auc" in logged


def _odd_test_split(data_dir, target):
    """A test list of tiny-dataset frames holding an odd number of instances, so that a
    DistributedSampler over 2 processes would have to pad (duplicate) one: the test frames, plus
    one training frame with an odd instance count if needed."""
    from collections import Counter

    from dttd.data.dttd_mobile import DTTDMobileDataset

    root = main_dataset_root(data_dir)

    def counts(split):
        ds = DTTDMobileDataset(root, root / "config" / split, num_points=32, crop_size=32)
        return Counter(ds.instance_frames())

    per_frame = counts("test_data_list.txt")
    frames = sorted(per_frame)
    if sum(per_frame.values()) % 2 == 0:
        train = counts("train_data_list.txt")
        extra = next(f for f in sorted(train) if train[f] % 2 == 1)
        frames.append(extra)
        per_frame[extra] = train[extra]
    target.write_text("\n".join(frames) + "\n")
    return sum(per_frame[f] for f in frames)


@pytest.mark.slow
@pytest.mark.ddp
def test_ddp_metrics_match_single_process_eval(tiny_cli, tiny_data_dir, tmp_path):
    count = _odd_test_split(tiny_data_dir, tmp_path / "odd_test.txt")
    assert count % 2 == 1
    split = f"data.test_split={tmp_path / 'odd_test.txt'}"
    # 2 CPU processes (gloo). The test split is evaluated without DistributedSampler padding,
    # so the pooled metrics equal a single-process evaluation of the same checkpoint.
    _, run_dir = tiny_cli("train.py", "trainer=ddp_cpu", "test_ckpt=last", split, timeout=300)
    ddp = _metrics(run_dir)
    assert ddp["run"]["world_size"] == 2
    ckpt = ddp["run"]["tested_checkpoint"]
    _, eval_dir = tiny_cli("eval.py", f"ckpt_path={ckpt}")
    single = _metrics(eval_dir)
    assert single["run"]["world_size"] == 1
    assert ddp["all"]["count"] == single["all"]["count"] == count
    # AUCs and rates must be exactly equal. The median pose errors take one instance's value, so
    # they carry the ~1e-8 float32 round-off between DDP's kernels (one thread per process, no
    # oneDNN) and the single process's; the per-instance CSV below is equal to its 6 digits.
    medians = (
        "rot_err_median",
        "rot_err_sym_median",
        "rot_err_shape_median",
        "trans_err_median",
        "mssd_ar",
    )
    for ddp_block, single_block in [
        (ddp["all"], single["all"]),
        *((ddp["per_object"][k], single["per_object"].get(k)) for k in ddp["per_object"]),
    ]:
        assert set(ddp_block) == set(single_block or {})
        assert {k: v for k, v in ddp_block.items() if k not in medians} == {
            k: v for k, v in single_block.items() if k not in medians
        }
        for k in medians:
            assert ddp_block[k] == pytest.approx(single_block[k], rel=1e-6)
    assert list(ddp["per_object"]) == list(single["per_object"])
    assert torch.load(ckpt, weights_only=True)["dttd"]["num_classes"] == 10
    with open(run_dir / "test" / "per_instance.csv") as f:
        ddp_rows = sorted(map(tuple, csv.reader(f)))
    with open(eval_dir / "test" / "per_instance.csv") as f:
        single_rows = sorted(map(tuple, csv.reader(f)))
    header = next(r for r in ddp_rows if r[0] == "frame")
    exact = header.index("rot_err_deg")  # frame, class, ADD, ADD-S, ADD(S), depth-ADD before it
    assert len(ddp_rows) == len(single_rows)
    for a, b in zip(ddp_rows, single_rows, strict=True):
        assert a[:exact] == b[:exact]  # equal digits
        if a[0] != "frame":  # the pose errors carry float32 round-off (see above)
            for name, x, y in zip(header[exact:], a[exact:], b[exact:], strict=True):
                tol = 1e-3 if name.endswith("_deg") else 2e-6
                assert float(x) == pytest.approx(float(y), abs=tol), name


@pytest.mark.ddp
@pytest.mark.slow
@pytest.mark.parametrize("model", [("model=m2p1", "cdl=none"), ("model=densefusion",)])
def test_ddp_trains_networks_without_a_decoder(tiny_cli, model):
    """find_unused_parameters is off (conf/trainer/ddp*.yaml): every parameter built must get a
    gradient, so cdl=none builds no decoder and DenseFusion has none."""
    _, run_dir = tiny_cli("train.py", "trainer=ddp_cpu", "debug=fast", *model, timeout=300)
    run = _metrics(run_dir)["run"]
    assert run["world_size"] == 2
    assert run["cdl"]["reference"] == "none"
