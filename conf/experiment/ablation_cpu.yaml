# @package _global_
# Sweep preset for `make ablation` on a 2-core CPU: the CPU preset's widths (experiment=cpu) on a
# smaller synthetic dataset (400 training frames, ~1.7k instances), 64 points, 48-px crops, batch
# 24 and 3 epochs (~215 optimiser steps: the main job's validation ADD reaches most of its gain in
# its first 215 steps), fp32, so that every sweep of sweeps/ runs on 2 cores within the budget
# the README states (`python -m dttd.reports estimate` gives the current estimate). Its figures
# show trends at smoke scale, not the paper's numbers.
# fp32, like the CPU preset: on CPUs without bf16 units (AVX512-BF16/AMX) bf16 autocast is several
# times slower than fp32 (benchmarks/bench_model.py measures bf16 where it is native).
# The sweeps were measured on `data=synthetic` (the broader scene mix), not the main job's
# tabletop scenes: this keeps their job keys, so `make ablation` reuses the finished jobs.
defaults:
  - cpu
  - override /data: synthetic
  - _self_

preset: ablation_cpu
preset_description: CPU widths, 400 synthetic training frames, 64 points, 3 epochs, fp32 (sweeps)

data:
  num_points: 64
  crop_size: 48
  num_model_points: 128
  batch_size: 24
  eval_batch_size: 64
  cache_crops: none         # the measured sweep ran without the CPU preset's crop cache (job keys)
  synthetic:
    num_train_frames: 400
    num_val_frames: 40
    num_test_frames: 60

optim:
  cosine_over: steps        # epoch-bound jobs (the measured sweep's schedule, so its job keys)

trainer:
  max_epochs: 3
  max_time: "00:00:20:00"   # safety net only (3 epochs take 2-4 min): the test stage always runs
  precision: 32-true
  log_every_n_steps: 10

extras:
  print_config: false
