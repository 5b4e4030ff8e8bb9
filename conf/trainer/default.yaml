# Arguments of lightning.pytorch.Trainer (the entry point adds callbacks, loggers, plugins).
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: null           # with max_time, stop mid-epoch when the budget is spent
max_epochs: 10
max_time: null              # "DD:HH:MM:SS"; a wall-clock budget on top of max_epochs
accelerator: cpu
devices: 1
precision: 32-true
gradient_clip_val: null
accumulate_grad_batches: 1
check_val_every_n_epoch: 1
num_sanity_val_steps: 0
log_every_n_steps: 10
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
deterministic: false
benchmark: false
enable_model_summary: true
