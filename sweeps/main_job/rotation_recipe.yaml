# The CPU preset's rotation recipe, one lever at a time: the main job (`make train`'s defaults,
# experiment=cpu, its 13-minute budget) once per variant, as measured in
# docs/results/main_job_history.md (the recipe table; its "variant" names are these row labels).
# `paper` is the paper's settings at the CPU widths, `levers+...` the first levers, `recipe` the
# CPU preset as shipped (conf/experiment/cpu.yaml), `recipe-X` / `recipe+X` the shipped recipe
# with one lever removed / added. The variants whose lever left the code (`levers+coords`,
# `recipe+texture_copy`, `recipe+point_moments`) ran at commit d59cd50 and before.
#
# Not a paper table, so not in `make ablation`: the runner's default set is sweeps/*.yaml, and
# this file is in sweeps/main_job/ (named by its path below sweeps/). Every job is a full main
# job (13 minutes on 2 cores, 18 jobs: about 4 hours). The main job is time-limited, so its jobs
# run ONE AT A TIME with every core (`--workers 1`; two at a time would halve each job's steps):
#   python -m dttd.reports estimate main_job/rotation_recipe            # the jobs, nothing run
#   python -m dttd.reports run main_job/rotation_recipe --workers 1     # run the missing ones
#   python -m dttd.reports tables main_job/rotation_recipe              # the table, run nothing
# Jobs go to outputs/sweeps/cpu/jobs/<key>/, the table to reports/cpu/rotation_recipe.md; a
# finished job is reused. `-o KEY=VALUE` adds an override to every job: the history table's rows
# were measured on `-o data=synthetic_tabletop` (the low-noise tables, before the main job moved
# to the noise mix), those up to the appearance copy classifier with the 8-epoch step schedule
# (`-o trainer.max_epochs=8 -o optim.cosine_over=steps -o trainer.max_time=00:00:40:00`;
# `recipe-budget` is the shipped recipe with that schedule). One row alone is one main job:
# `python -m dttd.reports multirun main_job/rotation_recipe` prints each row's command line.
# The rows exist at the cpu scale only (at_scale), where they replace the sweep preset
# (experiment=ablation_cpu) by the main job's (experiment=cpu).
name: rotation_recipe
title: "The CPU preset's rotation recipe: the main job once per lever setting"
published: null
per_object: true
overrides: []             # one run per variant, the main job's seed (as measured)
rows:
  - label: paper          # the paper's settings at the CPU preset's widths
    overrides:
      - model.rotation_repr=quat
      - model.center_points=false
      - model.decoder_init_scale=1.0
      - model.symmetry_copies=0
      - model.dropout=0.1
      - "model.rgb_dropout=[0.3,0.15,0.15]"
      - loss.symmetry_target=nearest
      - loss.symmetry_warmup_epochs=0
      - optim.decay_margin=0.02
    at_scale: &main_job {cpu: [experiment=cpu]}
  # The first levers (6D rotation, centred points, an object-sized decoder output at init, no
  # lr/w decay) on the paper's settings, with a shape-symmetric loss for 3 or 8 epochs.
  - label: levers+sym_warmup3
    overrides:
      - model.rotation_repr=6d
      - model.center_points=true
      - model.decoder_init_scale=0.03
      - model.symmetry_copies=0
      - model.dropout=0.1
      - "model.rgb_dropout=[0.3,0.15,0.15]"
      - loss.symmetry_target=nearest
      - loss.symmetry_warmup_epochs=3
      - optim.decay_margin=1e-6
    at_scale: *main_job
  - label: levers+sym_loss
    overrides:
      - model.rotation_repr=6d
      - model.center_points=true
      - model.decoder_init_scale=0.03
      - model.symmetry_copies=0
      - model.dropout=0.1
      - "model.rgb_dropout=[0.3,0.15,0.15]"
      - loss.symmetry_target=nearest
      - loss.symmetry_warmup_epochs=8
      - optim.decay_margin=1e-6
    at_scale: *main_job
  # The shipped recipe with one lever changed.
  - {label: recipe+sym_weight0.3, overrides: [loss.symmetry_weight=0.3], at_scale: *main_job}
  - {label: recipe-head_context, overrides: [model.head_context=false], at_scale: *main_job}
  - label: recipe-budget
    overrides: [trainer.max_epochs=8, optim.cosine_over=steps]
    at_scale: *main_job
  - {label: recipe-head_norm, overrides: [model.head_norm=false], at_scale: *main_job}
  - label: recipe-appearance_copy
    overrides: [model.copy_classifier=pooled]
    at_scale: *main_job
  - label: recipe-fit_gt-copy64
    overrides: [model.copy_fit_pose=raw, model.copy_points=32]
    at_scale: *main_job
  - {label: recipe-copy64, overrides: [model.copy_points=32], at_scale: *main_job}
  - {label: recipe+copy128, overrides: [model.copy_points=128], at_scale: *main_job}
  - {label: recipe-fp32, overrides: [trainer.precision=auto], at_scale: *main_job}
  - label: recipe-field_lr-copy_eval128
    overrides: ["optim.lr_scale={}", model.copy_points_eval=0]
    at_scale: *main_job
  - label: recipe-field_lr30-copy_eval128
    overrides: [optim.lr_scale.AppearanceCopyClassifier=10, model.copy_points_eval=0]
    at_scale: *main_job
  - label: recipe-field_lr30
    overrides: [optim.lr_scale.AppearanceCopyClassifier=10]
    at_scale: *main_job
  - {label: recipe+crop64, overrides: [data.crop_size=64], at_scale: *main_job}
  - {label: recipe+rgb16, overrides: [model.rgb_base_width=16], at_scale: *main_job}
  - {label: recipe, overrides: [], at_scale: *main_job}    # the CPU preset as shipped
