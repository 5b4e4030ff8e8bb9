"""Composing the project's configs the way the entry points do (one helper for every test)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, open_dict

import dttd.lit.config  # noqa: F401  (registers schemas and resolvers)

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"


def compose_config(
    overrides: Sequence[str],
    output_dir: Path | str,
    data_dir: Path | str | None = None,
    name: str = "train",
    config_dir: Path | str = CONF,
) -> DictConfig:
    """Compose ``conf/<name>.yaml`` with ``overrides`` and fill in the run-time paths (Hydra
    fills them when it runs an entry point; a composed config has no run)."""
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        cfg = compose(name, overrides=list(overrides))
    with open_dict(cfg):
        cfg.paths.output_dir = str(output_dir)
        cfg.paths.work_dir = str(REPO)
        if data_dir is not None:
            cfg.paths.data_dir = str(data_dir)
    return cfg
