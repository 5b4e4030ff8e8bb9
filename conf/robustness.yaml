# Robustness curve: `python src/robustness.py ckpt_path=<run>/checkpoints/best.ckpt`.
# Evaluates one checkpoint (as src/eval.py does, with its own training config) on the test scenes
# of `data` at each LiDAR noise strength in `strengths`, then writes robustness.{csv,md,png}: ADD
# AUC and the appearance-symmetry-aware median rotation error against the mean depth-ADD, the
# centroid + identity baseline beside the model. Only the test split of each strength is generated.
defaults:
  - robustness_schema
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic_tabletop_dttd   # the DTTD-like scenes: depth-ADD 0.01 .. 0.41 m over 0 .. 2
  - cdl: none
  - model: m8p4
  - trainer: cpu
  - logger: none
  - experiment: cpu
  - debug: null

task_name: robustness
tags: []
seed: 42
ckpt_path: ???              # required
baseline: true
strengths: [0.0, 0.25, 0.5, 1.0, 1.5, 2.0]
frames_dir: null
frames_list: null
overlays: false

extras:
  print_config: false
  ignore_warnings: true
