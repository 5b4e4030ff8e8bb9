"""Robustness curve of a checkpoint: test scenes at several depth-noise strengths.

python src/robustness.py ckpt_path=<run>/checkpoints/best.ckpt
python src/robustness.py ckpt_path=... strengths=[0,0.5,1,2] data=synthetic_tabletop
"""

import hydra
from omegaconf import DictConfig

import dttd.lit.config  # noqa: F401  (registers the config schemas and resolvers)
from dttd.jobs.robustness import robustness_curve
from dttd.lit.disk import disk_errors


@hydra.main(version_base="1.3", config_path="../conf", config_name="robustness")
def main(cfg: DictConfig) -> None:
    with disk_errors(cfg.paths.output_dir):  # a full disk: a message naming the run's dir
        robustness_curve(cfg)


if __name__ == "__main__":
    main()
