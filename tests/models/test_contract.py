"""The pose-network contract (dttd.models.contract), run over every model config in conf/model/,
and DenseFusion's parameter counts against the official release."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf
from tests.compose import CONF, compose_config
from tests.models.conftest import make_batch

from dttd.lit.module import DTTDLitModule
from dttd.models import DenseFusion, PoseLoss, full_model_config, model_label
from dttd.models.contract import check_pose_output
from dttd.models.summary import OFFICIAL_DENSEFUSION, PSP_CLASSIFIER, parameter_table

MODEL_CONFIGS = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))
SCALE_PRESETS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))

# The official PoseNet (21 classes, 1000 points) and its PSPNet; the PSPNet's classifier
# (Linear(256, 256) + Linear(256, 21)) is built there but never run, and left out here.
OFFICIAL_PSPNET = 17_455_224
UNUSED_PSP_CLASSIFIER = 256 * 256 + 256 + 256 * 21 + 21


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _module(model: str, tmp_path, extra=(), config_dir=CONF) -> tuple[DTTDLitModule, object]:
    cfg = compose_config([f"model={model}", "experiment=tiny", *extra], tmp_path,
                         config_dir=config_dir)  # fmt: skip
    resolved = OmegaConf.to_container(cfg, resolve=True)
    module = DTTDLitModule(
        net=full_model_config(resolved["model"]),
        cdl=resolved["cdl"],
        loss=resolved["loss"],
        optim=resolved["optim"],
        num_classes=5,
    )
    return module, cfg


def test_every_family_has_a_scale_file_for_every_preset():
    """A model family without a file for a preset would silently run at the paper's widths."""
    families = sorted(p.name for p in (CONF / "model" / "scale").iterdir() if p.is_dir())
    assert {"dttdnet", "densefusion"} <= set(families)
    for family in families:
        have = sorted(p.stem for p in (CONF / "model" / "scale" / family).glob("*.yaml"))
        assert have == SCALE_PRESETS, family


@pytest.mark.parametrize("model", MODEL_CONFIGS)
def test_every_model_config_meets_the_contract_and_trains(model, tmp_path):
    module, cfg = _module(model, tmp_path)
    net = module.net
    assert net is not None
    batch = make_batch(B=3, S=32, N=cfg.data.num_points, num_classes=5)
    out = module(batch)
    check_pose_output(out, 3, cfg.data.num_points)
    R, t, conf = net.select_pose(out)
    assert R.shape == (3, 3, 3) and t.shape == (3, 3) and conf.shape == (3,)
    torch.testing.assert_close(
        R @ R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-4, rtol=0
    )
    parts = module.loss_fn(out, batch, torch.zeros(3, dtype=torch.bool))
    parts["loss"].backward()
    unused = [n for n, p in net.named_parameters() if p.requires_grad and p.grad is None]
    assert not unused, f"{model}: parameters without a gradient (DDP needs none): {unused[:5]}"
    assert model_label(dict(cfg.model)) != "?"


def test_labels_name_the_variant():
    assert model_label({"_target_": "dttd.models.DTTDNet", "modality_layers": 2,
                        "pointwise_layers": 1, "gff": True}) == "m2p1+GFF"  # fmt: skip
    assert model_label({"_target_": "dttd.models.DenseFusion"}) == "DenseFusion"


def test_full_model_config_fills_constructor_defaults():
    full = full_model_config({"_target_": "dttd.models.DenseFusion", "num_points": 64})
    assert full["num_points"] == 64 and full["up_channels"] == [256, 64, 64]
    assert "num_classes" not in full
    assert full_model_config(full) == full


def test_check_pose_output_names_the_broken_key():
    out = {"quat": torch.zeros(2, 5, 4), "trans": torch.zeros(2, 5, 3)}
    with pytest.raises(ValueError, match="no 'conf'"):
        check_pose_output(out, 2, 5)
    out["conf"] = torch.zeros(2, 4)
    with pytest.raises(ValueError, match=r"'conf' has shape \(2, 4\), expected \(2, 5\)"):
        check_pose_output(out, 2, 5)
    check_pose_output({k: v[:, :1] for k, v in out.items()}, 2, 5)  # one pose per instance


def test_densefusion_selects_cdl_none_and_refuses_a_chamfer_loss(tmp_path):
    cfg = compose_config(["model=densefusion"], tmp_path)
    assert cfg.cdl.reference == "none"
    with pytest.raises(ValueError, match="has none \\(no decoder\\): use cdl=none"):
        _module("densefusion", tmp_path, ["cdl=cad"])


def test_cdl_none_builds_no_decoder(tmp_path):
    module, _ = _module("m2p1", tmp_path, ["cdl=none"])
    assert module.net is not None and module.net.geometry.decoder is None
    module, _ = _module("m2p1", tmp_path, ["cdl=cad"])
    assert module.net is not None and module.net.geometry.decoder is not None


def test_densefusion_parameter_count_matches_the_official_posenet():
    net = DenseFusion(21, num_points=1000)
    assert _count(net.rgb) + UNUSED_PSP_CLASSIFIER == OFFICIAL_PSPNET
    assert UNUSED_PSP_CLASSIFIER == PSP_CLASSIFIER
    assert _count(net) + UNUSED_PSP_CLASSIFIER == OFFICIAL_DENSEFUSION
    assert abs(_count(net) - OFFICIAL_DENSEFUSION) / OFFICIAL_DENSEFUSION < 0.01
    assert dict(parameter_table(net))["total"] == _count(net)


def test_densefusion_output_does_not_depend_on_other_instances():
    """Per-class heads gather each instance's own class: a mixed-class batch is exact."""
    torch.manual_seed(0)
    net = DenseFusion(5, num_points=32, rgb_base_width=8, psp_channels=16, up_channels=(8, 8, 8),
                      d_rgb=8, point_widths=(8, 8), fusion_widths=(16, 16),
                      head_widths=(16, 8, 8)).eval()  # fmt: skip
    batch = make_batch(B=3, S=32, N=32, num_classes=5)
    with torch.no_grad():
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
        one = net(
            batch["rgb"][1:2], batch["points"][1:2], batch["choose"][1:2], batch["obj_id"][1:2]
        )
    torch.testing.assert_close(out["trans"][1:2], one["trans"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out["quat"][1:2], one["quat"], atol=1e-5, rtol=1e-5)


def test_pose_loss_accepts_every_model_output(tmp_path):
    loss = PoseLoss(cdl_reference="none", cdl_weight=0.0)
    module, cfg = _module("densefusion", tmp_path)
    batch = make_batch(B=2, S=32, N=cfg.data.num_points, num_classes=5)
    parts = loss(module(batch), batch, torch.zeros(2, dtype=torch.bool))
    assert torch.isfinite(parts["loss"]) and float(parts["chamfer"]) == 0.0


def _readme_example() -> tuple[str, str]:
    """The Python and YAML blocks of the README's "Adding a model" section."""
    import re

    text = (CONF.parent / "README.md").read_text(encoding="utf-8")
    section = re.split(r"\n##+ ", text.split("### Adding a model", 1)[1], maxsplit=1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    (yaml,) = re.findall(r"```yaml\n(.*?)```", section, flags=re.S)
    return code, yaml


def test_the_readme_example_model_trains(tmp_path, monkeypatch):
    import shutil
    import sys
    import types

    code, yaml = _readme_example()
    module = types.ModuleType("dttd.models.point_mlp")
    exec(compile(code, "README.md (Adding a model)", "exec"), module.__dict__)
    monkeypatch.setitem(sys.modules, "dttd.models.point_mlp", module)
    conf = tmp_path / "conf"
    shutil.copytree(CONF, conf)
    (conf / "model" / "point_mlp.yaml").write_text(yaml)
    lit, cfg = _module("point_mlp", tmp_path, config_dir=conf)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    assert resolved["cdl"]["reference"] == "none"
    batch = make_batch(B=2, S=32, N=cfg.data.num_points, num_classes=5)
    out = lit(batch)
    lit.loss_fn(out, batch, torch.zeros(2, dtype=torch.bool))["loss"].backward()
    assert model_label(resolved["model"]) == "PointMLP"


def test_a_refining_densefusion_needs_unused_parameters_under_ddp(tmp_path):
    """The refiner is idle until it starts and the estimator frozen after: DDP must be told."""
    from types import SimpleNamespace

    from lightning.pytorch.strategies import DDPStrategy

    module, _ = _module("densefusion", tmp_path, ["model.refine_iterations=1"])
    module._trainer = SimpleNamespace(strategy=DDPStrategy(find_unused_parameters=False))
    with pytest.raises(ValueError, match="find_unused_parameters=true"):
        module.on_fit_start()
    module._trainer = SimpleNamespace(strategy=DDPStrategy(find_unused_parameters=True))
    module.on_fit_start()


def test_the_module_passes_the_ground_truth_pose_to_a_network_that_wants_it(tmp_path):
    """``model.copy_fit_pose=gt``: the module's forward hands the batch's pose to the network,
    whose appearance term then comes from the fit under that pose."""
    extra = ["model.symmetry_copies=8", "model.rotation_repr=6d",
             "model.copy_classifier=appearance", "model.copy_fit_pose=gt"]  # fmt: skip
    module, cfg = _module("m2p1", tmp_path, extra)
    assert module.net is not None and module.net.wants_fit_pose
    batch = make_batch(B=3, S=32, N=cfg.data.num_points, num_classes=5)
    out = module(batch)
    assert out["appearance_fit"].shape == (3,)
    without = {k: v for k, v in batch.items() if k not in ("R", "t")}
    assert "appearance_fit" not in module(without)
