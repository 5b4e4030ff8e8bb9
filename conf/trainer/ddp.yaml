# Multi-GPU / multi-node DDP: `trainer=ddp trainer.devices=4 trainer.num_nodes=2`.
# Under SLURM (srun, or hydra/launcher=submitit_slurm) Lightning reads ranks and the master
# address from the SLURM environment; devices x num_nodes must match the allocation.
defaults:
  - default

accelerator: gpu
devices: 4
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: nccl
  find_unused_parameters: false
sync_batchnorm: true
precision: bf16-mixed
use_distributed_sampler: true
