# Paper table "CDL supervised by": M8P4+GFF with the Chamfer loss on the LiDAR depth, on the CAD
# model (the paper's choice), and without CDL (docs/REFERENCE.md section 5).
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run ablation_cdl
# Or as a plain Hydra multirun:
#   python src/train.py -m experiment=ablation_cpu model=m8p4 +gff=true seed=0,1,2 cdl=depth,cad,none
name: ablation_cdl
title: "CDL ablation: M8P4+GFF with the Chamfer loss supervised by LiDAR depth, the CAD model, or nothing"
published: cdl
per_object: true
overrides:
  - model=m8p4
  - +gff=true
  - seed=0,1,2
rows:
  - label: M8P4+GFF, CDL on LiDAR depth
    published: M8P4+GFF, CDL on LiDAR depth
    overrides: [cdl=depth]
  - label: M8P4+GFF, CDL on CAD model
    published: M8P4+GFF, CDL on CAD model
    overrides: [cdl=cad]
  - label: M8P4+GFF, no CDL
    overrides: [cdl=none]
claims:
  - {claim: CDL on the CAD model beats CDL on LiDAR depth, better: "M8P4+GFF, CDL on CAD model", than: "M8P4+GFF, CDL on LiDAR depth"}
  - {claim: CDL on the CAD model beats no CDL, better: "M8P4+GFF, CDL on CAD model", than: "M8P4+GFF, no CDL"}
