# The paper's robustness claim against its baseline (its Figures 1 and 8): DTTDNet (M8P4 + GFF,
# CDL on the CAD model) and DenseFusion trained and tested on synthetic iPhone-LiDAR data of
# increasing noise strength, the levels of robustness_noise.yaml (its M8P4 + GFF jobs are this
# file's DTTDNet jobs, run once). The paper: DTTDNet's ADD stays flat as depth-ADD grows, where
# DenseFusion's climbs.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run comparison_noise
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu data=synthetic data.root=null seed=0,1 'data.synthetic.lidar.strength=0.03,0.25,1.0,2.0' model=m8p4 +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu data=synthetic data.root=null seed=0,1 'data.synthetic.lidar.strength=0.03,0.25,1.0,2.0' model=densefusion
name: comparison_noise
title: "DTTDNet against DenseFusion under depth noise: ADD versus depth-ADD on synthetic LiDAR data"
published: null           # the paper shows this as a figure, not a table
per_object: false
overrides:
  - data=synthetic        # explicit: experiment=paper would otherwise select DTTD-Mobile
  - data.root=null        # generated data even when the other sweeps get -o data.root=...
  - seed=0,1
  - data.synthetic.lidar.strength=0.03,0.25,1.0,2.0
rows:
  - label: DTTDNet (M8P4 + GFF)
    overrides: [model=m8p4, +gff=true, cdl=cad]
  - label: DenseFusion
    overrides: [model=densefusion]
