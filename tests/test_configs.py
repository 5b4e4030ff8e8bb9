"""Every config group and variant composes through Hydra's compose API and validates."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf, open_dict

from dttd.lit.config import ConfigError, EvalConfig, TrainConfig, validate_config

CONF = Path(__file__).resolve().parents[1] / "conf"
VARIANTS = {
    "m0p6": (0, 6),
    "m2p1": (2, 1),
    "m2p2": (2, 2),
    "m2p4": (2, 4),
    "m4p2": (4, 2),
    "m8p4": (8, 4),
}


def _compose(overrides=(), name="train", hydra=False):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(name, overrides=list(overrides), return_hydra_config=hydra)
    if not hydra:
        with open_dict(cfg):  # no Hydra run here: give the run-time paths concrete values
            cfg.paths.output_dir = "/tmp/dttd-test-output"
            cfg.paths.work_dir = "/tmp"
    return cfg


def test_default_config_is_cpu_preset_without_gff():
    cfg = _compose()
    validate_config(cfg, TrainConfig)
    assert cfg.preset == "cpu"
    assert "gff" not in cfg  # absent unless appended (docs/REFERENCE.md section 4)
    assert cfg.model.gff is False
    # The CPU preset's default variant is m2p1 (conf/experiment/cpu.yaml); the command line wins.
    assert (cfg.model.modality_layers, cfg.model.pointwise_layers) == (2, 1)
    assert cfg.model.attention_dropout == 0.0
    chosen = _compose(["model=m8p4"])
    assert (chosen.model.modality_layers, chosen.model.pointwise_layers) == (8, 4)
    paper = _compose(["experiment=paper"])
    assert (paper.model.modality_layers, paper.model.pointwise_layers) == (8, 4)
    assert paper.model.attention_dropout is None
    assert cfg.model.num_points == cfg.data.num_points
    assert cfg.data._target_ == "dttd.data.datamodule.DTTDDataModule"
    assert cfg.data.source == "synthetic"
    assert cfg.logger.wandb.offline is True
    assert "wandb" in cfg.logger and cfg.callbacks.model_checkpoint.monitor == "val/add_auc"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_composes(variant):
    cfg = _compose([f"model={variant}"])
    validate_config(cfg, TrainConfig)
    assert (cfg.model.modality_layers, cfg.model.pointwise_layers) == VARIANTS[variant]


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["model=m8p4", "+gff=true"], True),
        (["++gff=true"], True),
        (["+gff=false"], False),
        (["model=m2p1"], False),
    ],
)
def test_gff_forms(overrides, expected):
    cfg = _compose(overrides)
    validate_config(cfg, TrainConfig)
    assert cfg.model.gff is expected
    assert ("gff" in cfg) is any("gff" in o for o in overrides)


@pytest.mark.parametrize("reference", ["cad", "cad_posed", "depth", "none"])
def test_cdl_group(reference):
    cfg = _compose([f"cdl={reference}"])
    validate_config(cfg, TrainConfig)
    assert cfg.cdl.reference == reference
    assert (cfg.cdl.weight == 0.0) is (reference == "none")


@pytest.mark.parametrize("trainer", ["cpu", "gpu", "ddp", "ddp_cpu"])
def test_trainer_group(trainer):
    cfg = _compose([f"trainer={trainer}"])
    validate_config(cfg, TrainConfig)
    if trainer == "ddp_cpu":
        assert cfg.trainer.devices == 2
        assert cfg.trainer.strategy.process_group_backend == "gloo"
    if trainer == "ddp":
        assert cfg.trainer.strategy.process_group_backend == "nccl"


@pytest.mark.parametrize("logger", ["wandb", "csv", "none"])
def test_logger_group(logger):
    cfg = _compose([f"logger={logger}"])
    validate_config(cfg, TrainConfig)
    assert (list(cfg.logger) if cfg.logger else []) == ([] if logger == "none" else [logger])


def test_wandb_online_via_override_or_environment(monkeypatch):
    assert _compose(["logger.wandb.offline=false"]).logger.wandb.offline is False
    monkeypatch.setenv("WANDB_MODE", "online")
    assert _compose().logger.wandb.offline is False


def test_paper_preset_uses_paper_widths():
    cfg = _compose(["experiment=paper"])
    validate_config(cfg, TrainConfig)
    assert cfg.preset == "paper"
    assert cfg.model.num_points == 1000 and cfg.data.num_model_points == 500
    assert cfg.model.d_rgb == 256 and cfg.model.modality_d_model == 256
    assert cfg.model.pointwise_d_model == 512 and cfg.model.rgb_base_width == 64
    assert (cfg.optim.lr, cfg.optim.min_lr, cfg.optim.weight_decay) == (1e-5, 1e-6, 0.05)
    assert cfg.optim.decay_margin == 0.033
    assert cfg.trainer.accelerator == "gpu"
    assert cfg.data.source == "dttd_mobile"
    # The command line still wins over the preset's choices.
    cfg = _compose(["experiment=paper", "data=synthetic", "trainer=ddp", "trainer.devices=8"])
    assert cfg.data.source == "synthetic" and cfg.trainer.devices == 8


def test_data_group_defaults_to_tabletop_scenes_and_sweeps_use_the_dttd_like_tables():
    from dttd.data.synthetic import SyntheticConfig

    tabletop = {"table_probability": 1.0, "resting_pose": "upright", "texture_style": "distinct"}
    for name in ("train", "eval"):
        extra = ["ckpt_path=/x.ckpt"] if name == "eval" else []
        cfg = _compose(extra, name=name)
        assert cfg.data.source == "synthetic"
        assert {k: cfg.data.synthetic[k] for k in tabletop} == tabletop
        SyntheticConfig.from_dict(OmegaConf.to_container(cfg.data.synthetic))  # valid fields
    # data=synthetic leaves the generator's defaults: the 60/40 table/floating mix, any face
    # down, repeating prints.
    assert not set(tabletop) & set(_compose(["data=synthetic"]).data.synthetic)
    # The sweep presets: the tabletop scenes with DTTD-Mobile's depth error, a fixed schedule,
    # the main job's recipe, full training batches.
    dttd_like = _compose(["data=synthetic_tabletop_dttd"]).data.synthetic
    for preset, frames, epochs in (("ablation_cpu", 800, 3), ("ablation_smoke", 200, 1)):
        cfg = _compose([f"experiment={preset}"])
        assert {k: cfg.data.synthetic[k] for k in tabletop} == tabletop
        assert cfg.data.synthetic.lidar == dttd_like.lidar
        assert cfg.data.synthetic.camera_elevation_deg == dttd_like.camera_elevation_deg
        assert cfg.data.synthetic.num_train_frames == frames and cfg.trainer.max_epochs == epochs
        assert cfg.optim.cosine_over == "steps" and cfg.data.drop_last is True
        assert cfg.model.copy_classifier == "appearance" and cfg.model.rotation_repr == "6d"
    # The command line still picks the data over the sweep preset's choice.
    chosen = _compose(["experiment=ablation_cpu", "data=synthetic"]).data.synthetic
    assert not set(tabletop) & set(chosen) and chosen.num_train_frames == 800


def test_tiny_and_debug_presets_compose():
    cfg = _compose(["experiment=tiny", "debug=fast", "model=m2p1", "+gff=true"])
    validate_config(cfg, TrainConfig)
    assert cfg.preset == "tiny" and cfg.trainer.fast_dev_run == 1 and cfg.model.gff is True


def test_callbacks_none():
    cfg = _compose(["callbacks=none"])
    validate_config(cfg, TrainConfig)
    assert not cfg.callbacks


def test_eval_config_composes():
    cfg = _compose(["ckpt_path=/x.ckpt"], name="eval")
    assert cfg.task_name == "eval" and cfg.frames_dir is None
    with pytest.raises(ConfigError, match="not a file"):
        validate_config(cfg, EvalConfig)


@pytest.mark.parametrize("launcher", ["joblib", "submitit_slurm", "submitit_local"])
def test_sweep_launchers_compose(launcher):
    cfg = _compose([f"hydra/launcher={launcher}"], hydra=True)
    assert launcher.split("_")[0] in cfg.hydra.launcher._target_.lower()


def test_slurm_gpu_launcher_requests_a_gpu_and_takes_the_partition_from_the_command_line():
    from omegaconf import OmegaConf

    cfg = _compose(["hydra/launcher=slurm_gpu"], hydra=True)
    launcher = cfg.hydra.launcher
    assert "slurm" in launcher._target_.lower()
    assert launcher.gpus_per_node == 1 and launcher.timeout_min >= 12 * 60
    assert launcher.partition is None and launcher.account is None  # the cluster's defaults
    given = _compose(["hydra/launcher=slurm_gpu", "hydra.launcher.partition=gpu",
                      "hydra.launcher.account=lab42"], hydra=True).hydra.launcher  # fmt: skip
    assert (given.partition, given.account) == ("gpu", "lab42")
    assert OmegaConf.select(given, "cpus_per_task") == 8


# ------------------------------------------------------------------ fail fast on bad configs
def test_unknown_key_override_fails_while_composing():
    with pytest.raises(ConfigCompositionException, match="modality_layer"):
        _compose(["model.modality_layer=3"])


def test_appended_unknown_key_fails_validation_with_suggestion():
    cfg = _compose(["+model.modality_layer=3"])
    with pytest.raises(ConfigError, match=r"modality_layer.*did you mean 'modality_layers'"):
        validate_config(cfg, TrainConfig)


def test_appended_unknown_data_key_fails_validation():
    cfg = _compose(["+data.num_point=3"])
    with pytest.raises(ConfigError, match=r"data.num_point.*did you mean 'num_points'"):
        validate_config(cfg, TrainConfig)


@pytest.mark.parametrize(
    "override", ["model.modality_layers=abc", "optim.lr=fast", "cdl.weight=heavy", "seed=x"]
)
def test_wrong_type_fails(override):
    with pytest.raises(ConfigCompositionException):
        _compose([override])


def test_bad_values_fail_validation():
    with pytest.raises(ConfigError, match="gff must be true or false"):
        validate_config(_compose(["+gff=maybe"]), TrainConfig)
    cfg = _compose()
    cfg.cdl.reference = "lidar"
    with pytest.raises(ConfigError, match=r"cdl\.reference"):
        validate_config(cfg, TrainConfig)
    cfg = _compose(["train=false", "test=false"])
    with pytest.raises(ConfigError, match="nothing to do"):
        validate_config(cfg, TrainConfig)


def test_wrong_type_in_target_arguments_fails():
    cfg = _compose()
    with open_dict(cfg):
        cfg.data.batch_size = "sixteen"
    with pytest.raises(ConfigError, match=r"data\.batch_size"):
        validate_config(cfg, TrainConfig)


def test_resolved_config_has_no_interpolations():
    from dttd.lit.config import resolved_container

    text = OmegaConf.to_yaml(resolved_container(_compose(["+gff=true"])))
    assert "${" not in text and "gff: true" in text
