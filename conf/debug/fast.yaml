# @package _global_
# Lightning's fast_dev_run: one train/val/test batch, no checkpoints, no logger output.
# Composes with any variant: `python src/train.py debug=fast model=m2p1 +gff=true`.
task_name: debug
trainer:
  fast_dev_run: 1
  max_time: null
extras:
  print_config: false
