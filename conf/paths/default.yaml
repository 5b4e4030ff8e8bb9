defaults:
  - paths_schema
  - _self_

root_dir: ${project_root:}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs
# Everything a run writes (checkpoints, tables, logger files) goes under its Hydra output dir.
output_dir: ${hydra:runtime.output_dir}
work_dir: ${hydra:runtime.cwd}
