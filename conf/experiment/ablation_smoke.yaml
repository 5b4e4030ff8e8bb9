# @package _global_
# `make ablation SCALE=smoke`: every sweep of sweeps/ with one seed and a few dozen optimiser
# steps on a small DTTD-like tabletop set, to check the whole pipeline (jobs, tables, figures)
# in a few minutes per sweep. Nothing is learnt at this length: its tables are not results.
defaults:
  - ablation_cpu
  - _self_

preset: ablation_smoke
preset_description: the sweep preset at smoke length (200 training frames, 1 epoch; a pipeline check, not results)

data:
  synthetic:
    num_train_frames: 200
    num_val_frames: 20
    num_test_frames: 30

trainer:
  max_epochs: 1
  max_time: "00:00:10:00"
