# The paper's main comparison: DTTDNet (M8P4 + GFF with CDL on the CAD model, its final method)
# against DenseFusion, its strongest baseline, on the same data with the same seeds, twice:
# - "DenseFusion": the same optimiser steps (the scale preset's epochs). DenseFusion's CPU widths
#   make its step cost what DTTDNet's m2p1 costs (conf/model/scale/densefusion/), less than
#   M8P4 + GFF's, so at the same steps it gets less time;
# - "DenseFusion (equal time)": the same wall-clock budget as M8P4 + GFF: the preset's epochs
#   times the measured step-time ratio of the two models at that scale
#   (`python tools/probe_equal_time.py [--preset tiny]`, rounded; 3 -> 6 epochs at the cpu
#   scale, 1 -> 2 at smoke, 1 -> 3 at tiny, whose widths differ). The row exists only where the
#   ratio was measured (at_scale). At the paper scale both models train the paper's 100
#   epochs, where they converge: the paper's protocol, the same-steps row.
# On the scale's data, as every paper table: at experiment=paper DTTD-Mobile (or -o data.root=...),
# at experiment=ablation_cpu the generated scene mix (so the DTTDNet row is the GFF table's own
# job, run once). The same two models across the noise levels of the robustness sweep:
# comparison_noise.yaml.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run comparison
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu seed=0,1,2 model=m8p4 +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu seed=0,1,2 model=densefusion
#   python src/train.py -m experiment=ablation_cpu seed=0,1,2 model=densefusion trainer.max_epochs=6
name: comparison
title: "DTTDNet against DenseFusion (the paper's main comparison)"
published: comparison     # table in dttd.reports.published
per_object: true          # also write the per-object table (paper Table 2 layout)
overrides:
  - seed=0,1,2
rows:
  - label: DTTDNet (M8P4 + GFF)
    published: DTTDNet (M8P4 + GFF, CDL on CAD)
    overrides: [model=m8p4, +gff=true, cdl=cad]
  - label: DenseFusion
    published: DenseFusion
    overrides: [model=densefusion]
  - label: DenseFusion (equal time)
    published: DenseFusion
    overrides: [model=densefusion]
    at_scale:
      cpu: [trainer.max_epochs=6]
      smoke: [trainer.max_epochs=2]
      tiny: [trainer.max_epochs=3]
claims:
  - {claim: DTTDNet beats DenseFusion (same steps), better: DTTDNet (M8P4 + GFF), than: DenseFusion}
  - claim: DTTDNet beats DenseFusion (same time)
    better: DTTDNet (M8P4 + GFF)
    than: DenseFusion (equal time)
