"""Evaluate a checkpoint with its own training config.

python src/eval.py ckpt_path=<run>/checkpoints/best.ckpt           # test split -> tables
python src/eval.py ckpt_path=... data=dttd_mobile data.root=...   # another data source
python src/eval.py ckpt_path=... frames_dir=<dir>                 # unlabeled frames -> poses
"""

import hydra
from omegaconf import DictConfig

import dttd.lit.config  # noqa: F401  (registers the config schemas and resolvers)
from dttd.jobs.run import evaluate
from dttd.lit.disk import disk_errors


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    with disk_errors(cfg.paths.output_dir):  # a full disk: a message naming the run's dir
        evaluate(cfg)


if __name__ == "__main__":
    main()
