# @package _global_
# CPU scale preset (the DEFAULT): the paper's structure (every variant, GFF, every CDL
# reference) at reduced widths and point counts, sized so that the main job (`make train`)
# trains and tests on a 2-core laptop within its 13-minute budget. Figures are therefore not the
# paper's. The main job's variant is m2p1, the cheapest per sample that fuses both ways, so that
# the budget buys the most samples (benchmarks/bench_models.py measures each variant). Any
# variant runs at this preset with `model=...` on the command line.
defaults:
  - override /model: m2p1

preset: cpu
preset_description: reduced widths and points for CPUs, same structure as the paper

# Model widths per model family: conf/model/scale/<family>/cpu.yaml (each model's own file).

data:
  num_points: 128
  crop_size: 48
  num_model_points: 100
  batch_size: 32
  eval_batch_size: 64
  num_workers: 1
  # Decode every crop once into RAM (tens of MB here): the worker then only samples and
  # augments, and leaves the second core to training (same figures; training is deterministic).
  cache_crops: preload
  # Validation runs every val_check_interval steps on both splits: 75 frames of each split's
  # 150 (about 330 instances, a fixed subset) halve its cost; the test splits stay whole.
  val_frames: 75

loss:
  symmetry_target: canonical  # the regression target is one fixed copy (the symmetry head's)
  symmetry_weight: 0.01

optim:
  lr: 2.0e-3                # measured against 1e-3 and 4e-3: docs/results/main_job.md
  min_lr: 1.0e-5
  warmup_epochs: 0.2
  # The DenseFusion-style decay (x0.3 on lr and w once validation ADD falls below the margin)
  # fired after 2-3 epochs on this data and then all but stopped learning: off (a margin no run
  # reaches); the cosine schedule decays the rate instead.
  decay_margin: 1.0e-6
  # The cosine runs over whichever of the epochs and the 13 minutes ends first, so every
  # machine ends its budget annealed and a faster one makes more epochs in the same minutes
  # (docs/results/main_job_history.md, "What the main job does and what it measured").
  cosine_over: budget
  # DenseFusion's refiner (model.refine_iterations > 0) starts once the mean validation ADD(S)
  # is below this: the release's 0.013 m is far below what this scale reaches.
  refine_margin: 0.05
  # The appearance copy classifier's colour field is a small regression of its own (the
  # pixels' colours at their ground-truth object coordinates) that learns too slowly at the
  # network's rate (docs/results/main_job_history.md, the recipe table).
  # (A network without that classifier, e.g. DenseFusion's pooled one, trains as before; the
  # run's log says the scale was not applied.)
  lr_scale:
    AppearanceCopyClassifier: 30.0
  fused: true               # AdamW in one pass over the parameters (benchmarks/bench_train_step.py)

trainer:
  max_epochs: 16
  max_time: "00:00:13:00"   # the budget: the test stage always runs after it
  # fp32 even where the CPU has native bf16 (AMX, AVX512-BF16): at these widths DTTDNet's
  # training step is slower under bf16 autocast (CPU attention's bf16 backward), as
  # benchmarks/bench_models.py measures ("cpu m2p1 train" against its "bf16" row).
  # `trainer.precision=auto` picks bf16 there (the paper preset's widths gain from it).
  precision: 32-true
  log_every_n_steps: 20
  # Validate (both splits) every this many steps, across epoch ends, so the learning curve
  # shows when the model gets there, not only the epochs' ends.
  val_check_interval: 200
  check_val_every_n_epoch: null
