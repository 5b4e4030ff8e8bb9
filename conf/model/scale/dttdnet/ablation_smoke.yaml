# DTTDNet for the CPU sweeps (experiment=ablation_smoke): the CPU preset's widths and recipe.
defaults:
  - cpu
  - _self_
