"""The main job's two test splits (data.extra_sets), the per-frame noise mix and the
robustness curve."""

from __future__ import annotations

import csv
import json

import pytest
from hydra.utils import instantiate
from torch.utils.data import ConcatDataset

from dttd.data.synthetic import SyntheticConfig, config_hash
from dttd.data.synthetic.generate import frame_noise
from dttd.jobs.robustness import robustness_curve
from dttd.jobs.run import train
from dttd.lit.config import ConfigError

from ..compose import compose_config


def test_main_job_low_noise_split_is_the_tabletop_data(tmp_path):
    """The default data's low-noise set is data=synthetic_tabletop itself (same frames), its
    main split the DTTD-like scenes at strength 1, trained on a per-frame mix."""
    main = instantiate(compose_config([], tmp_path, tmp_path).data)
    tabletop = instantiate(compose_config(["data=synthetic_tabletop"], tmp_path, tmp_path).data)
    dttd = instantiate(compose_config(["data=synthetic_tabletop_dttd"], tmp_path, tmp_path).data)
    low_noise, joins_training = main.extra_sets["low_noise"]
    assert joins_training
    assert low_noise.synthetic_root() == tabletop.synthetic_root()
    assert main.eval_set_names == [None, "low_noise"]
    assert main.eval_set_label(None) == "dttd_level"
    assert main.synthetic_config["train_strength_range"] == [0.0, 2.0]
    # Its test frames are data=synthetic_tabletop_dttd's (the range acts on training frames).
    without_range = {k: v for k, v in main.synthetic_config.items() if k != "train_strength_range"}
    assert without_range == dttd.synthetic_config


def test_train_strength_range_draws_one_strength_per_training_frame():
    cfg = SyntheticConfig(train_strength_range=(0.5, 1.5))
    strengths = [frame_noise(cfg, "train", i).strength for i in range(50)]
    assert all(0.5 <= s <= 1.5 for s in strengths)
    assert max(strengths) - min(strengths) > 0.5  # spread over the range
    assert strengths == [frame_noise(cfg, "train", i).strength for i in range(50)]  # seeded
    assert frame_noise(cfg, "test", 3) is cfg.lidar and frame_noise(cfg, "val", 3) is cfg.lidar
    assert config_hash(SyntheticConfig(train_strength_range=None)) == config_hash(SyntheticConfig())
    assert config_hash(cfg) != config_hash(SyntheticConfig())
    for bad in ((1.5, 0.5), (-1.0, 1.0), (1.0,)):
        with pytest.raises(ValueError, match="train_strength_range"):
            SyntheticConfig(train_strength_range=bad)


@pytest.mark.parametrize(
    "sets, message",
    [
        (
            {"low": {"synthetic": {}, "trian": True}},
            r"data.extra_sets.low: unknown keys \['trian'\]",
        ),
        ({"low": {"train": True}}, r"data.extra_sets.low: needs a 'synthetic'"),
        ({"low": {"synthetic": {}, "train": "yes"}}, r"data.extra_sets.low.train must be"),
        ({"low": {"synthetic": {"lidar": {"strength": -1}}}}, r"data.extra_sets.low: .*strength"),
        ({"bad-name": {"synthetic": {}}}, r"plain identifier"),
    ],
)
def test_extra_sets_bad_input_names_the_key(tmp_path, sets, message):
    from dttd.data.datamodule import DTTDDataModule

    with pytest.raises(ValueError, match=message):
        DTTDDataModule("synthetic", data_dir=tmp_path, extra_sets=sets)


def test_two_splits_validated_tested_and_curved(tiny_cfg, tmp_path):
    cfg = tiny_cfg("trainer.max_epochs=2", output_dir=tmp_path / "run")
    summary = train(cfg)
    sets = summary["test"]["sets"]
    assert list(sets) == ["dttd_level", "low_noise"]
    for label, prefix in (("dttd_level", "test"), ("low_noise", "test_low_noise")):
        metrics = json.loads((tmp_path / "run" / prefix / "metrics.json").read_text())
        assert metrics["run"]["eval_set"] == label
        assert metrics["all"]["count"] == sets[label]["results"]["all"]["count"] > 0
        assert "baseline" in metrics and (tmp_path / "run" / prefix / "per_object.md").is_file()
        assert f"{prefix}/add_auc" in summary["metrics"]
    # The splits differ in noise: the DTTD-like one is far noisier.
    depth = {k: v["results"]["all"]["depth_add"] for k, v in sets.items()}
    assert depth["dttd_level"] > 2 * depth["low_noise"]
    rows = list(csv.DictReader(open(tmp_path / "run" / "learning_curve.csv")))
    assert len(rows) == 2 and rows[0]["val_low_noise/add_auc"] and rows[0]["val/add_auc"]


def test_training_set_joins_the_low_noise_training_frames(tiny_cfg, tmp_path):
    dm = instantiate(tiny_cfg(output_dir=tmp_path / "x").data)
    dm.prepare_data()
    dm.setup("fit")
    assert isinstance(dm.train_dataset, ConcatDataset)
    own, extra = dm.train_dataset.datasets
    assert len(dm.train_dataset) == len(own) + len(extra) and len(extra) > 0
    assert extra is dm.extra_sets["low_noise"][0].train_dataset


def test_robustness_curve_of_a_checkpoint(tiny_cfg, tiny_data_dir, tmp_path):
    run = train(tiny_cfg(output_dir=tmp_path / "run"))
    out = tmp_path / "curve"
    cfg = compose_config(
        ["experiment=tiny", f"ckpt_path={run['best_ckpt']}", "strengths=[0,2]"],
        out, tiny_data_dir, name="robustness",
    )  # fmt: skip
    result = robustness_curve(cfg)
    rows = list(csv.DictReader(open(out / "robustness.csv")))
    assert [float(r["strength"]) for r in rows] == [0.0, 2.0]
    assert float(rows[0]["depth_add_m"]) == 0.0 < float(rows[1]["depth_add_m"])
    assert all(r["baseline/add_auc"] != "" for r in rows)
    assert (out / "robustness.png").is_file() and (out / "strength_2" / "test").is_dir()
    assert result["rows"][1]["model/add_auc"] == float(rows[1]["model/add_auc"])
    bad = compose_config(["experiment=tiny", f"ckpt_path={run['best_ckpt']}", "strengths=[1,-1]"],
                         out, tiny_data_dir, name="robustness")  # fmt: skip
    with pytest.raises(ConfigError, match="strengths"):
        robustness_curve(bad)
