# @package _global_
# Smallest working scale, for tests and smoke runs: a few synthetic frames of a few objects,
# minimal widths, 32 points, one short epoch. Runs end-to-end in seconds on one core.
preset: tiny
preset_description: minimal widths and data for tests and smoke runs

# Model widths per model family: conf/model/scale/<family>/tiny.yaml.

data:
  num_points: 32
  crop_size: 32
  num_model_points: 32
  batch_size: 4
  eval_batch_size: 4
  num_workers: 0
  progress: false
  generator_workers: 1
  synthetic:
    num_train_frames: 6
    num_val_frames: 2
    num_test_frames: 3
    width: 128
    height: 96
    objects_per_frame: [2, 3]
    object_ids: [1, 4, 10]
    num_cad_points: 200

optim:
  lr: 1.0e-3
  min_lr: 1.0e-5
  warmup_epochs: 0.5
  decay_margin: 0.05

trainer:
  max_epochs: 1
  max_time: null
  precision: 32-true
  log_every_n_steps: 1
  enable_model_summary: false

extras:
  print_config: false
