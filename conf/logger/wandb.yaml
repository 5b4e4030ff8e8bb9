# Weights & Biases, OFFLINE by default: no account or network needed; the run lands in
# <run>/wandb/ and can be uploaded later with `wandb sync <run>/wandb/offline-run-*`.
# Online: `logger.wandb.offline=false`, or WANDB_MODE=online in the environment.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  offline: ${wandb_offline:}
  project: dttd
  entity: null
  name: null
  group: ""
  tags: ${tags}
  job_type: ${task_name}
  log_model: false
  id: null                  # set from the checkpoint when resuming, so the run continues
  prefix: ""
