# Training entry point: `python src/train.py [group=option ...] [key=value ...]`.
# The order of the defaults list is the merge order: later entries override earlier ones, the
# experiment preset (scale) overrides the groups, debug overrides everything.
defaults:
  - train_schema            # typed schema (dttd/lit/config.py): unknown keys / bad types fail
  - _self_                  # this file's values are the base; the groups below override them
  - paths: default
  - hydra: default
  - data: synthetic_tabletop_noise_mix  # the paper's setting | synthetic_tabletop | synthetic_tabletop_dttd | synthetic | dttd_mobile | ycb_video
  - cdl: cad                # before model: a model without a decoder selects cdl=none
  - model: m8p4
  - trainer: cpu
  - logger: wandb
  - callbacks: default
  - experiment: cpu         # scale preset: cpu (default, laptop-sized) | paper (GPU) | tiny (tests)
  - debug: null             # debug=fast: a couple of batches, no checkpoints or loggers

task_name: train
tags: []
seed: 42

train: true                 # fit the model
test: true                  # then evaluate on the test split
test_ckpt: best             # which weights to test after training: best | last
ckpt_path: null             # resume: a checkpoint (last.ckpt) of an earlier run
resume_in_place: true       # resume writes into that run's own directory (checkpoints, tables,
                            # W&B); false: into this invocation's new output directory
baseline: true              # also score the centroid + identity baseline on the test split

# loss.*: the schema's (dttd.lit.config.LossConfig, PoseLoss's defaults); presets set their own.

nonfinite_loss:             # a NaN / inf training loss
  action: stop              # stop: error naming step, epoch, batch, frames | skip: skip the batch
  max_consecutive: 10       # skip: stop after more than this many skipped batches in a row
  max_fraction: 0.1         # skip: stop when more than this fraction of an epoch is skipped

optim:
  lr: 1.0e-5
  min_lr: 1.0e-6
  weight_decay: 0.05
  betas: [0.9, 0.999]
  warmup_epochs: 1.0
  decay_margin: 0.033       # metres, mean validation ADD(S)
  decay_factor: 0.3
  decay_margin_factor: 0.8
  refine_margin: 0.013      # metres, mean validation ADD(S): a refiner starts training below it
  cosine_over: steps        # steps | budget: also end the cosine when trainer.max_time runs out
  lr_scale: {}              # {submodule path or class name: factor}: that part at factor x the curve
  fused: false              # AdamW's fused kernel (all parameters in one pass) instead of its loop

extras:
  print_config: true
  ignore_warnings: true
