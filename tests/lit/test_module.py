"""DTTDLitModule end to end on tiny synthetic data: variants, outputs, resume, reproducibility."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch

from dttd.jobs.run import evaluate, train
from dttd.lit.config import ConfigError

VARIANTS = ["m0p6", "m2p1", "m2p2", "m2p4", "m4p2", "m8p4"]


@pytest.mark.parametrize(
    ("variant", "extra"),
    [(v, ()) for v in VARIANTS]
    + [("m8p4", ("+gff=true", "cdl=cad_posed")), ("m2p1", ("+gff=true", "cdl=depth"))]
    + [("m0p6", ("cdl=none",))],
)
def test_fast_dev_run_train_and_test_every_variant(tiny_cfg, variant, extra):
    cfg = tiny_cfg(f"model={variant}", "debug=fast", *extra)
    summary = train(cfg)
    metrics = summary["metrics"]
    assert torch.isfinite(torch.tensor(metrics["train/loss_step"]))
    net = summary["test"]["results"]
    assert net["all"]["count"] > 0
    assert 0.0 <= metrics["test/add_auc"] <= 100.0
    assert "test_baseline/add_auc" in metrics
    written = json.loads(open(cfg.paths.output_dir + "/test/metrics.json").read())
    assert written["run"]["net"]["modality_layers"] == cfg.model.modality_layers
    assert written["run"]["net"]["gff"] is ("+gff=true" in extra)


def test_tiny_run_writes_the_documented_outputs(tiny_cfg, tmp_path):
    out = tmp_path / "run"
    summary = train(tiny_cfg("trainer.max_epochs=2", output_dir=out))
    assert (out / "checkpoints" / "last.ckpt").is_file()
    assert (out / "checkpoints" / "best.ckpt").is_file()
    assert (out / "config_resolved.yaml").is_file()
    test_dir = out / "test"
    for name in (
        "metrics.json",
        "per_object.md",
        "per_object.csv",
        "per_object.json",
        "per_instance.csv",
        "poses.csv",
        "accuracy_curve.png",
        "comparison.md",
    ):
        assert (test_dir / name).is_file(), name
    metrics = json.loads((test_dir / "metrics.json").read_text())
    count = metrics["all"]["count"]
    assert count == sum(b["count"] for b in metrics["per_object"].values())
    assert metrics["baseline"]["all"]["count"] == count
    assert metrics["run"]["preset"] == "tiny"
    assert metrics["run"]["tested_checkpoint"] == summary["best_ckpt"]
    with open(test_dir / "per_instance.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == count and all(r["frame"].startswith("synthetic") for r in rows)
    # the instances' MSSD and diameters give the pooled AR MSSD again (the sweep claims' figure)
    from dttd.reports.stats import read_per_instance

    recall = read_per_instance(test_dir / "per_instance.csv")["mssd_recall"]
    assert 100 * recall.mean() == pytest.approx(metrics["all"]["mssd_ar"], abs=1e-6)
    per_object = json.loads((test_dir / "per_object.json").read_text())
    assert [r["object"] for r in per_object[-2:]] == ["all (pooled)", "mean of objects"]
    assert "baseline (centroid, identity R)" in (test_dir / "comparison.md").read_text()

    for key in ("train/loss_epoch", "train/loss_add_epoch", "train/loss_chamfer_epoch"):
        assert key in summary["metrics"], key
    for key in ("train/w", "train/lr", "val/add_auc", "val/adds_auc", "val/add_mean", "val/loss"):
        assert key in summary["metrics"], key
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=False)
    assert (
        ckpt["dttd"]["num_classes"] == 10
    )  # max object id of the tiny data and ckpt["dttd"]["loss_w"] == pytest.approx(0.015)
    assert "DenseFusionDecay" in ckpt["callbacks"]
    assert ckpt["lr_schedulers"][0]["scale"] == 1.0
    assert not any(k.startswith(("_metrics", "val_loss")) for k in ckpt["state_dict"])


def _weights(path):
    return torch.load(path, weights_only=False)["state_dict"]


def _same_weights(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture
def bitwise_deterministic():
    """One thread and torch's native kernels: multi-threaded oneDNN kernels reduce in varying
    order, which Adam amplifies; this way seeded runs must agree bit for bit."""
    threads, mkldnn = torch.get_num_threads(), torch.backends.mkldnn.enabled
    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False
    yield
    torch.set_num_threads(threads)
    torch.backends.mkldnn.enabled = mkldnn


def _different_weights(a, b):
    return any(not torch.allclose(a[k].float(), b[k].float(), atol=1e-3) for k in a)


class _Interrupt(pl.Callback):
    """Simulates a crash at the start of epoch ``at`` (after epoch ``at - 1`` was checkpointed)."""

    def __init__(self, at: int) -> None:
        self.at = at

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch == self.at:
            raise RuntimeError("simulated interruption")


@pytest.mark.slow
def test_seeded_runs_reproduce_and_resume_matches_uninterrupted(
    tiny_cfg, tmp_path, bitwise_deterministic
):
    overrides = ("trainer.max_epochs=2", "test_ckpt=last", "optim.decay_margin=10.0")
    # decay_margin=10 m forces a decay after every validation: the resume must replay it exactly.
    full = train(tiny_cfg(*overrides, output_dir=tmp_path / "full"))
    again = train(tiny_cfg(*overrides, output_dir=tmp_path / "again"))
    assert _same_weights(_weights(full["last_ckpt"]), _weights(again["last_ckpt"]))
    assert full["metrics"]["test/add_or_adds_auc"] == again["metrics"]["test/add_or_adds_auc"]
    other_seed = train(tiny_cfg(*overrides, "seed=7", output_dir=tmp_path / "other"))
    assert _different_weights(_weights(full["last_ckpt"]), _weights(other_seed["last_ckpt"]))

    with pytest.raises(RuntimeError, match="simulated interruption"):
        train(tiny_cfg(*overrides, output_dir=tmp_path / "cut"), extra_callbacks=[_Interrupt(1)])
    last = tmp_path / "cut" / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["epoch"] == 0
    resumed = train(tiny_cfg(*overrides, f"ckpt_path={last}", output_dir=tmp_path / "resumed"))
    assert resumed["output_dir"] == str((tmp_path / "cut").resolve())  # resume_in_place

    final = torch.load(resumed["last_ckpt"], weights_only=False)
    reference = torch.load(full["last_ckpt"], weights_only=False)
    assert _same_weights(final["state_dict"], reference["state_dict"])
    assert final["lr_schedulers"] == reference["lr_schedulers"]
    assert (
        final["optimizer_states"][0]["state"][0]["step"]
        == reference["optimizer_states"][0]["state"][0]["step"]
    )
    assert final["lr_schedulers"][0]["scale"] == pytest.approx(0.3**2)  # two decays
    assert final["dttd"]["loss_w"] == pytest.approx(reference["dttd"]["loss_w"])
    assert final["callbacks"]["DenseFusionDecay"] == reference["callbacks"]["DenseFusionDecay"]
    for key in ("test/add_auc", "test/adds_auc", "test/add_lt_2cm"):
        assert resumed["metrics"][key] == full["metrics"][key], key


@pytest.mark.slow
def test_resume_tests_the_same_best_checkpoint_as_an_uninterrupted_run(
    tiny_cfg, tmp_path, bitwise_deterministic
):
    """Lightning forgets the best score when the checkpoint dir changes: resuming in place keeps
    it, so the default ``test_ckpt=best`` tests the same weights."""
    overrides = ("trainer.max_epochs=3",)
    full = train(tiny_cfg(*overrides, output_dir=tmp_path / "full"))
    with pytest.raises(RuntimeError, match="simulated interruption"):
        train(tiny_cfg(*overrides, output_dir=tmp_path / "cut"), extra_callbacks=[_Interrupt(2)])
    last = tmp_path / "cut" / "checkpoints" / "last.ckpt"
    resumed = train(tiny_cfg(*overrides, f"ckpt_path={last}", output_dir=tmp_path / "new"))
    assert Path(resumed["tested_ckpt"]).parent == (tmp_path / "cut" / "checkpoints").resolve()
    for key in ("test/add_auc", "test/adds_auc", "test/add_lt_2cm"):
        assert resumed["metrics"][key] == full["metrics"][key], key

    elsewhere = train(
        tiny_cfg(
            *overrides, f"ckpt_path={last}", "resume_in_place=false", output_dir=tmp_path / "own"
        )
    )
    assert elsewhere["output_dir"] == str(tmp_path / "own")


def test_eval_from_checkpoint_reuses_the_run_config(tiny_cfg, tmp_path):
    run = train(tiny_cfg("model=m2p1", "+gff=true", output_dir=tmp_path / "run"))
    # A checkpoint from a run without Hydra's .hydra/ dir: the eval falls back on the hparams.
    ev = evaluate(
        tiny_cfg(f"ckpt_path={run['best_ckpt']}", name="eval", output_dir=tmp_path / "ev")
    )
    for key in ("test/add_auc", "test/adds_auc", "test_baseline/add_auc"):
        assert ev["metrics"][key] == pytest.approx(run["metrics"][key]), key
    written = json.loads((tmp_path / "ev" / "test" / "metrics.json").read_text())
    assert written["run"]["net"]["gff"] is True and written["run"]["net"]["modality_layers"] == 2


def test_eval_rejects_a_conflicting_model_override(tiny_cfg, tmp_path):
    from omegaconf import OmegaConf

    from dttd.jobs.run import merge_eval_config

    trained = tiny_cfg("model=m8p4", "+gff=true")
    asked = tiny_cfg("ckpt_path=/x.ckpt", "model=m2p1", name="eval")
    with pytest.raises(ConfigError, match=r"trained as m8p4\+GFF.*ask for m2p1"):
        merge_eval_config(asked, trained, ["model=m2p1"])
    with pytest.raises(ConfigError, match="m8p4\\+GFF"):
        merge_eval_config(tiny_cfg("ckpt_path=/x.ckpt", name="eval"), trained, ["+gff=false"])
    # Matching overrides and data overrides are fine; the model stays the checkpoint's.
    same = tiny_cfg("ckpt_path=/x.ckpt", "model=m8p4", "+gff=true", name="eval")
    merged = merge_eval_config(same, trained, ["model=m8p4", "+gff=true", "data.eval_batch_size=2"])
    assert merged.model.gff is True and merged.data.eval_batch_size == 2
    with pytest.raises(ConfigError, match="num_points is fixed"):
        merge_eval_config(same, trained, ["data.num_points=64"])
    assert OmegaConf.select(merged, "train") is None


def test_learning_curve_is_written_and_continues_on_resume(tiny_cfg, tmp_path):
    import csv as _csv

    out = tmp_path / "curve"
    train(tiny_cfg("trainer.max_epochs=2", output_dir=out))
    rows = list(_csv.DictReader((out / "learning_curve.csv").open()))
    assert [float(r["epoch"]) for r in rows] == [1.0, 2.0]
    minutes = [float(r["minutes"]) for r in rows]
    assert 0 < minutes[0] < minutes[1]
    assert {"val/add_auc", "val/rot_err_median", "val/rot_err_sym_median"} <= set(rows[0])
    assert (out / "learning_curve.png").stat().st_size > 1000
    train(tiny_cfg("trainer.max_epochs=3", f"ckpt_path={out}/checkpoints/last.ckpt",
                   output_dir=tmp_path / "resumed"))  # fmt: skip
    rows = list(_csv.DictReader((out / "learning_curve.csv").open()))
    assert [float(r["epoch"]) for r in rows] == [1.0, 2.0, 3.0]
    assert float(rows[2]["minutes"]) > float(rows[1]["minutes"])


def test_symmetry_warmup_switches_the_loss_after_its_epochs(tiny_cfg, tmp_path):
    """The shape-symmetric loss is on for exactly ``loss.symmetry_warmup_epochs``."""
    cfg = tiny_cfg("loss.symmetry_warmup_epochs=1", "trainer.max_epochs=2",
                   output_dir=tmp_path / "warm")  # fmt: skip
    seen = []

    class Probe(pl.Callback):
        def on_train_batch_start(self, trainer, module, batch, batch_idx):
            seen.append((trainer.current_epoch, module.in_symmetry_warmup()))

    train(cfg, extra_callbacks=[Probe()])
    assert {w for e, w in seen if e == 0} == {True}
    assert {w for e, w in seen if e == 1} == {False}


def test_shape_symmetry_table_pads_with_the_identity():
    from dttd.data.synthetic.objects import object_info
    from dttd.symmetry import shape_symmetry_table

    table, counts = shape_symmetry_table({0: object_info(1), 2: object_info(2)}, 4, steps=12)
    assert counts.tolist() == [4, 1, 24, 1]
    assert table.shape == (4, 24, 4, 4)  # the can: 12 steps x (identity, flip)
    torch.testing.assert_close(table[1], torch.eye(4).expand(24, 4, 4))  # no info: identity
    torch.testing.assert_close(table[0, 4:], torch.eye(4).expand(20, 4, 4))  # box: 4, padded


def test_the_cpu_recipe_trains_and_its_checkpoint_evaluates_the_same(tiny_cfg, tmp_path):
    """The CPU preset's rotation recipe (6D, centred points, pooled context, standardised head
    input, symmetry head with the appearance classifier and the data's shape symmetries) on tiny
    data: the head's copies come from the data, travel in the checkpoint, and
    a re-test from it gives the run's own figures."""
    recipe = ("model.rotation_repr=6d", "model.center_points=true", "model.symmetry_copies=72",
              "model.decoder_init_scale=0.03", "model.head_context=true",
              "model.head_norm=true", "model.copy_classifier=appearance",
              "loss.symmetry_target=canonical")  # fmt: skip
    run = train(tiny_cfg(*recipe, "trainer.max_epochs=1", output_dir=tmp_path / "run"))
    assert "train/loss_symmetry_epoch" in run["metrics"]
    assert "train/loss_appearance_epoch" in run["metrics"]
    state = torch.load(run["best_ckpt"], map_location="cpu", weights_only=True)["state_dict"]
    counts = state["net.symmetry_valid"].sum(-1)
    assert counts.max() > 1  # the tiny objects' shape symmetries reached the head
    assert state["net.symmetry_cost"].max() > 0  # and their distances between copies
    ev = evaluate(
        tiny_cfg(f"ckpt_path={run['best_ckpt']}", name="eval", output_dir=tmp_path / "ev")
    )
    for key in ("test/add_auc", "test/rot_err_sym_median", "test/mssd_ar"):
        assert ev["metrics"][key] == pytest.approx(run["metrics"][key]), key


def test_a_time_limited_run_with_the_budget_cosine_ends_annealed(tiny_cfg, tmp_path):
    """``optim.cosine_over=budget``: a run stopped by ``trainer.max_time`` long before its
    epochs ends at the minimum learning rate, not wherever its step schedule was."""
    run = train(tiny_cfg("trainer.max_epochs=1000", "trainer.max_time=00:00:00:08",
                         "optim.cosine_over=budget", "optim.lr=1e-3", "optim.min_lr=1e-5",
                         output_dir=tmp_path / "run"))  # fmt: skip
    ckpt = torch.load(run["last_ckpt"], map_location="cpu", weights_only=True)
    assert ckpt["epoch"] < 900  # the time limit stopped it
    lr = ckpt["optimizer_states"][0]["param_groups"][0]["lr"]
    assert lr < 1e-4, lr  # the step schedule would still be near 1e-3 here


def test_a_checkpoint_of_an_earlier_version_with_retired_levers_off_still_evaluates(
    tiny_cfg, tmp_path
):
    """A checkpoint whose recorded network has arguments this version dropped (at their off
    value) evaluates to the same figures; one that used a dropped lever is refused by name."""
    from dttd.checkpoint import CheckpointError

    run = train(tiny_cfg("trainer.max_epochs=1", output_dir=tmp_path / "run"))
    ckpt = torch.load(run["best_ckpt"], weights_only=False)
    for value, name in ((False, "off.ckpt"), (True, "on.ckpt")):
        ckpt["hyper_parameters"]["net"]["point_moments"] = value
        torch.save(ckpt, tmp_path / name)
    ev = evaluate(tiny_cfg(f"ckpt_path={tmp_path / 'off.ckpt'}", name="eval",
                           output_dir=tmp_path / "ev"))  # fmt: skip
    assert ev["metrics"]["test/add_auc"] == pytest.approx(run["metrics"]["test/add_auc"])
    with pytest.raises(CheckpointError, match=r"model.point_moments=True.*d59cd50"):
        evaluate(tiny_cfg(f"ckpt_path={tmp_path / 'on.ckpt'}", name="eval",
                          output_dir=tmp_path / "ev2"))  # fmt: skip
