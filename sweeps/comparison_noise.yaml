# The paper's robustness claim against its baseline (its Figures 1 and 8): DTTDNet (M8P4 + GFF,
# CDL on the CAD model) and DenseFusion trained and tested on DTTD-like tabletop scenes of
# increasing LiDAR strength, the levels of robustness_noise.yaml (its M8P4 + GFF jobs are this
# file's DTTDNet jobs, run once). The paper: DTTDNet's ADD stays flat as depth-ADD grows, where
# DenseFusion's climbs. At the short CPU scales (cpu, smoke, tiny), where neither model
# converges, DenseFusion trains for the same wall-clock time as M8P4 + GFF ("equal time", epochs
# from the measured step-time ratio, as in comparison.yaml); at the paper scale both train the
# paper's 100 epochs ("DenseFusion", the paper's protocol). comparison.yaml also has DenseFusion
# at the same steps at every scale, at the DTTD-like strength.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run comparison_noise
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu data=synthetic_tabletop_dttd data.root=null seed=0,1,2 'data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0' model=m8p4 +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu data=synthetic_tabletop_dttd data.root=null seed=0,1,2 'data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0' model=densefusion trainer.max_epochs=6
# (at experiment=paper: model=densefusion with the preset's epochs)
name: comparison_noise
title: "DTTDNet against DenseFusion under depth noise on DTTD-like tabletop scenes"
published: null           # the paper shows this as a figure, not a table
per_object: false
overrides:
  - data=synthetic_tabletop_dttd  # explicit: experiment=paper would otherwise select DTTD-Mobile
  - data.root=null        # generated data even when the other sweeps get -o data.root=...
  - seed=0,1,2
  - data.synthetic.lidar.strength=0.03,0.25,0.5,1.0,2.0
rows:
  - label: DTTDNet (M8P4 + GFF)
    overrides: [model=m8p4, +gff=true, cdl=cad]
  - label: DenseFusion      # the paper scale: both models train the paper's 100 epochs
    overrides: [model=densefusion]
    at_scale: {paper: []}
  - label: DenseFusion (equal time)
    overrides: [model=densefusion]
    at_scale:
      cpu: [trainer.max_epochs=6]
      smoke: [trainer.max_epochs=2]
      tiny: [trainer.max_epochs=3]
claims:
  - claim: DTTDNet is more accurate than DenseFusion, more so as the depth noise grows (same steps)
    better: DTTDNet (M8P4 + GFF)
    than: DenseFusion
    grows_with: data.synthetic.lidar.strength
  - claim: DTTDNet is more accurate than DenseFusion, more so as the depth noise grows (same time)
    better: DTTDNet (M8P4 + GFF)
    than: DenseFusion (equal time)
    grows_with: data.synthetic.lidar.strength
