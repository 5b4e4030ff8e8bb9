# Evaluation entry point: `python src/eval.py ckpt_path=<run>/checkpoints/best.ckpt`.
# With a checkpoint of a run made by src/train.py, the run's own saved config is re-composed
# (model, data preprocessing, preset), so the checkpoint is always evaluated as what it is; only
# the data source/split, trainer, logger and paths may be overridden here.
defaults:
  - eval_schema
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic_tabletop_noise_mix  # the main job's (a run's own config replaces it)
  - cdl: none               # not used by evaluation (before model, as in train.yaml)
  - model: m8p4
  - trainer: cpu
  - logger: none
  - experiment: cpu
  - debug: null

task_name: eval
tags: []
seed: 42
ckpt_path: ???              # required
baseline: true
frames_dir: null            # a directory of unlabeled frames (DTTD-Mobile layout, no poses)
frames_list: null           # optional file listing frame ids under frames_dir (default: all)
overlays: true              # write overlay images for frames_dir predictions

extras:
  print_config: true
  ignore_warnings: true
