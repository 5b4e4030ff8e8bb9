# Robustness to depth noise (the paper's claim; its Figures 1 and 8): DTTDNet variants trained and
# tested on synthetic iPhone-LiDAR data of increasing noise strength. Each strength is its own
# generated dataset (the dataset is keyed by its generator config). Calibration of the strength
# knob (mean depth-ADD): 0.03 ~ 0.009 m (YCB-Video-like), 0.1 ~ 0.027 m, 0.25 ~ 0.06 m,
# 0.5 ~ 0.12 m, 1.0 ~ 0.224 m (DTTD-Mobile-like), 2.0 ~ 0.375 m. Four strengths (0.009 m to
# 0.375 m) keep `make ablation` within 90 minutes on 2 cores; add 0.1 and 0.5 for a denser curve.
# The strength-1.0 jobs are the ablation tables' own jobs (same composed config), so they run once.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run robustness_noise
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu data=synthetic data.root=null model=m8p4 seed=0,1 'data.synthetic.lidar.strength=0.03,0.25,1.0,2.0' +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu data=synthetic data.root=null model=m8p4 seed=0,1 'data.synthetic.lidar.strength=0.03,0.25,1.0,2.0' cdl=cad
#   python src/train.py -m experiment=ablation_cpu data=synthetic data.root=null model=m8p4 seed=0,1 'data.synthetic.lidar.strength=0.03,0.25,1.0,2.0' +gff=true cdl=none
name: robustness_noise
title: "Robustness to depth noise: ADD versus depth-ADD on synthetic LiDAR data"
published: null           # the paper shows this as a figure, not a table
per_object: false
overrides:
  - data=synthetic        # explicit: experiment=paper would otherwise select DTTD-Mobile
  - data.root=null        # generated data even when the other sweeps get -o data.root=...
  - model=m8p4
  - seed=0,1
  - data.synthetic.lidar.strength=0.03,0.25,1.0,2.0
rows:
  - label: M8P4 + GFF
    overrides: [+gff=true, cdl=cad]
  - label: M8P4
    overrides: [cdl=cad]
  - label: M8P4 + GFF, no CDL
    overrides: [+gff=true, cdl=none]
