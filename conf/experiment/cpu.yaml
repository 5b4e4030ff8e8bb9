# @package _global_
# CPU scale preset (the DEFAULT): the paper's structure (every variant, GFF, every CDL
# reference) at reduced widths and point counts, sized so the main job (`make train`) trains and
# tests on a 2-core laptop in about 15 minutes. Figures are therefore not the paper's.
# The main job's variant is m2p1: on 2 cores it sees ~2.5x more samples in the time budget than
# m8p4 (110 vs 45 samples/s per training step, benchmarks/bench_model.py sizes). Any variant runs
# at this preset with `model=...` on the command line, which takes precedence over this default.
defaults:
  - override /model: m2p1

preset: cpu
preset_description: reduced widths and points for CPUs, same structure as the paper

model:
  rgb_base_width: 8
  psp_channels: 64
  up_channels: [32, 32, 32]
  d_rgb: 32
  point_widths: [16, 32]
  point_global_width: 128
  point_code_dim: 32
  decoder_widths: [64, 128]
  modality_d_model: 32
  modality_heads: 2
  modality_ffn: 64
  pointwise_d_model: 64
  pointwise_heads: 4
  pointwise_ffn: 64
  head_widths: [64, 32, 32]
  # CPU SDPA has no fused kernel with attention dropout: with it, each layer materialises its
  # (2N, 2N) maps and a Bernoulli mask (1.6x slower step at m8p4). Residual/FFN dropout stays.
  attention_dropout: 0.0

# Measured on the 2-core development machine (fp32; bf16 autocast was 5x slower there, as on
# most CPUs without native bf16): m2p1 trains at ~2.4 steps/s of 32 instances (~76 samples/s,
# data loading included), so the main job sees ~8 epochs of the default synthetic data (7.0k
# instances) in ~12 minutes.
data:
  num_points: 128
  crop_size: 48
  num_model_points: 100
  batch_size: 32
  eval_batch_size: 64
  num_workers: 1
  # Decode every crop once into RAM (~tens of MB here): the worker then only samples and
  # augments, and leaves the second core to training. Measured on the main job: 76-85 s per
  # epoch against ~125 s without (same figures; training is deterministic).
  cache_crops: preload

optim:
  lr: 1.0e-3
  min_lr: 1.0e-5
  warmup_epochs: 0.2
  decay_margin: 0.02

trainer:
  max_epochs: 8
  max_time: "00:00:13:00"   # safety net on top of the epochs: the test stage always runs
  precision: auto           # bf16 autocast where the CPU has native bf16 (AMX, AVX512-BF16), else fp32
  log_every_n_steps: 20
