# Two CPU processes with the gloo backend: exercises the DDP code paths without a GPU.
defaults:
  - default

accelerator: cpu
devices: 2
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
  find_unused_parameters: false
use_distributed_sampler: true
