# @package _global_
# Sweep preset for `make ablation` on a 2-core CPU: the main job's widths and rotation recipe
# (experiment=cpu: 6D rotation, symmetry head, appearance copy classifier, 128 points, 48-px
# crops, batch 32, fp32) on the DTTD-like tabletop scenes (data=synthetic_tabletop_dttd, where
# rotation is learnable and the depth error at LiDAR strength 1 is DTTD-Mobile's), trained for a
# fixed number of steps so that a job's figures do not depend on the machine's speed (the main
# job's 13-minute budget would). 3 epochs of 800 training frames (about 310 optimiser steps) fit
# every sweep of sweeps/ with 3 seeds into 3 hours on 2 cores (docs/results/cpu/README.md,
# "Wall times")
# (`python -m dttd.reports estimate` gives the estimate for the current machine).
# At this length the network learns position and the shape's orientation (its axis, a box's
# yaw up to its symmetry), not yet which symmetric copy the print tells apart: ADD-S and the
# shape-aware rotation error read learning here, ADD less so. The figures show trends at CPU
# scale, not the paper's numbers.
defaults:
  - cpu
  - override /data: synthetic_tabletop_dttd
  - _self_

preset: ablation_cpu
preset_description: CPU widths and rotation recipe, DTTD-like tabletop scenes (800 training frames), 3 epochs (sweeps)

data:
  # Every training batch full: on the development machine (torch 2.13 CPU) runs of this preset
  # whose epochs ended in a partial batch (5 instances) crashed in oneDNN's convolution backward
  # (heap corruption, seen under gdb); with full batches only they did not
  # (docs/results/cpu/README.md, "Full training batches only").
  drop_last: true
  val_frames: null          # every validation frame (once per epoch)
  synthetic:
    num_train_frames: 800
    num_val_frames: 60
    num_test_frames: 100

optim:
  cosine_over: steps        # a fixed schedule: the figures do not depend on the machine's speed
  warmup_epochs: 0.3

trainer:
  max_epochs: 3
  max_time: "00:00:30:00"   # a safety net only: the test stage always runs after it
  log_every_n_steps: 10
  val_check_interval: 1.0   # once per epoch (the main job validates by steps)
  check_val_every_n_epoch: 1

extras:
  print_config: false
