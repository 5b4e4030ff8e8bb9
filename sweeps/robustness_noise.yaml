# Robustness to depth noise (the paper's claim; its Figures 1 and 8): DTTDNet with and without
# GFF trained and tested on DTTD-like tabletop scenes of increasing LiDAR strength. Each strength
# is its own generated dataset (keyed by its generator config). Mean depth-ADD of the test data
# at each strength (docs/results/cpu/noise_calibration.md): 0.03 ~ 0.012 m (YCB-Video-like),
# 0.25 ~ 0.08 m, 0.5 ~ 0.13 m, 1.0 ~ 0.25 m (DTTD-Mobile-like), 2.0 ~ 0.41 m.
# The strength-1.0 jobs are the ablation tables' own jobs (same composed config), so they run once.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run robustness_noise
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu data=synthetic_tabletop_dttd data.root=null model=m8p4 seed=0,1,2 'data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0' +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu data=synthetic_tabletop_dttd data.root=null model=m8p4 seed=0,1,2 'data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0' cdl=cad
name: robustness_noise
title: "Robustness to depth noise: DTTDNet with and without GFF on DTTD-like tabletop scenes"
published: null           # the paper shows this as a figure, not a table
per_object: false
overrides:
  - data=synthetic_tabletop_dttd  # explicit: experiment=paper would otherwise select DTTD-Mobile
  - data.root=null        # generated data even when the other sweeps get -o data.root=...
  - model=m8p4
  - cdl=cad
  - seed=0,1,2
  - data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0
rows:
  - label: M8P4 + GFF
    overrides: [+gff=true]
  - label: M8P4
    overrides: []
claims:
  - claim: GFF helps under depth noise
    better: M8P4 + GFF
    than: M8P4
    grows_with: data.synthetic.lidar.strength
