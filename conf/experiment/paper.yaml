# @package _global_
# Paper scale (docs/REFERENCE.md section 1): the paper's widths (the schema defaults), N = 1000 points,
# M = 500 model points, the paper's schedule (AdamW 0.05, 1 epoch warm-up to 1e-5, cosine to
# 1e-6, decay at 0.033 m), the full DTTD-Mobile release, on a GPU.
#   python src/train.py experiment=paper data.root=/path/to/DTTD_Mobile
#   python src/train.py experiment=paper trainer=ddp trainer.devices=4
defaults:
  - override /data: dttd_mobile
  - override /trainer: gpu

preset: paper
preset_description: the paper's widths, 1000 points and schedule, full datasets, for a GPU

data:
  num_points: 1000
  crop_size: 160
  num_model_points: 500
  batch_size: 8
  num_workers: 8
  pin_memory: true

optim:
  lr: 1.0e-5
  min_lr: 1.0e-6
  warmup_epochs: 1.0
  decay_margin: 0.033

trainer:
  max_epochs: 100
  max_time: null
  log_every_n_steps: 50
