"""Every experiment preset sizes every model family: a preset without a family's scale file
would train that family at its constructor's (the paper's) widths without a word."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

CONF = Path(__file__).resolve().parents[1] / "conf"


def test_every_experiment_preset_has_a_scale_file_for_every_model_family():
    families = sorted(p.name for p in (CONF / "model" / "scale").iterdir() if p.is_dir())
    presets = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
    assert families and presets
    missing = [
        f"conf/model/scale/{family}/{preset}.yaml"
        for family in families
        for preset in presets
        if not (CONF / "model" / "scale" / family / f"{preset}.yaml").is_file()
    ]
    assert not missing, f"presets without the scale of a model family: {missing}"


def test_model_files_include_their_scale_unconditionally():
    """``optional`` would let a missing scale file pass silently; without it, composing a
    preset that lacks one fails naming the file."""
    for path in sorted((CONF / "model").glob("*.yaml")):
        defaults = OmegaConf.load(path).get("defaults") or []
        scales = [d for d in defaults if "scale/" in str(d)]
        assert all("optional" not in str(d) for d in scales), (path.name, scales)
