# @package hydra.launcher
# SLURM through submitit with one GPU per job, for the paper-scale sweeps:
#   python src/train.py -m hydra/launcher=slurm_gpu hydra.launcher.partition=<partition> \
#       hydra.launcher.account=<account> experiment=paper trainer=gpu ...
#   python -m dttd.reports run --scale paper --launcher slurm_gpu \
#       -o hydra.launcher.partition=<partition> -o hydra.launcher.account=<account>
# Partition and account come from the command line (null: the cluster's defaults); the
# timeout covers one paper-scale job (100 epochs of DTTD-Mobile on one GPU,
# docs/results/cluster_budget.md), and an interrupted job resumes from its last.ckpt when the
# sweep is rerun.
defaults:
  - submitit_slurm

partition: null
account: null
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 64
timeout_min: 1440
array_parallelism: 64
