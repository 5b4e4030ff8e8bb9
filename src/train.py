"""Train a DTTDNet variant, then evaluate it on the test split.

python src/train.py                                   # main job: CPU preset, synthetic data
python src/train.py model=m8p4 +gff=true cdl=cad       # a variant / ablation
python src/train.py experiment=paper trainer=gpu      # the paper's scale, on a GPU
python src/train.py ckpt_path=<run>/checkpoints/last.ckpt   # resume an interrupted run
"""

import hydra
from omegaconf import DictConfig

import dttd.lit.config  # noqa: F401  (registers the config schemas and resolvers)
from dttd.jobs.run import train
from dttd.lit.disk import disk_errors


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    with disk_errors(cfg.paths.output_dir):  # a full disk: a message naming the run's dir
        summary = train(cfg)
    # Returned for Hydra sweepers that optimise a figure (pooled test ADD AUC).
    return summary["metrics"].get("test/add_auc")


if __name__ == "__main__":
    main()
