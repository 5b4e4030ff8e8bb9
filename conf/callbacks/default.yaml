# Checkpoints (last + best by validation ADD AUC), the DenseFusion-style decay, rich progress
# (plus plain text lines when stdout is not a terminal).
# (The learning rate is logged by the module as train/lr, with or without a logger.)
model_checkpoint:           # best.ckpt: the best validation ADD AUC so far
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/add_auc
  mode: max
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
  enable_version_counter: false
last_checkpoint:            # last.ckpt: the state after every epoch (resume from it)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  save_last: false
  every_n_epochs: 1
  enable_version_counter: false
decay:
  _target_: dttd.lit.callbacks.DenseFusionDecay
  margin: ${optim.decay_margin}
  factor: ${optim.decay_factor}
  margin_factor: ${optim.decay_margin_factor}
  monitor: val/add_mean
refine_start:               # DenseFusion's refiner (model.refine_iterations > 0) starts here
  _target_: dttd.lit.callbacks.RefineStart
  margin: ${optim.refine_margin}
  monitor: val/add_mean
learning_curve:             # <run>/learning_curve.{csv,png}: validation figures against minutes
  _target_: dttd.lit.callbacks.LearningCurve
  dirpath: ${paths.output_dir}
progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
  refresh_rate: 1
  leave: true
text_progress:              # plain log lines (loss, ADD) when stdout is not a terminal (> log.txt)
  _target_: dttd.lit.callbacks.TextProgress
  every_n_steps: 50         # a line every this many training batches, and one per epoch
  when: auto                # auto (not a terminal) | always | never
model_summary:
  _target_: lightning.pytorch.callbacks.RichModelSummary
  max_depth: 1
