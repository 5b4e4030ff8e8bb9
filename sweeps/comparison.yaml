# The paper's main comparison: DTTDNet (M8P4 + GFF with CDL on the CAD model, its final method)
# against DenseFusion, its strongest baseline, on the same data with the same seeds and the same
# budget (the scale preset's epochs and time limit; at experiment=ablation_cpu DenseFusion's CPU
# widths make its training step cost what DTTDNet's m2p1 costs, conf/model/scale/densefusion/).
# On the scale's data, as every paper table: at experiment=paper DTTD-Mobile (or -o data.root=...),
# at experiment=ablation_cpu the generated scene mix (so the DTTDNet row is the GFF table's own
# job, run once). The same two models across the noise levels of the robustness sweep:
# comparison_noise.yaml.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run comparison
# Or as a plain Hydra multirun, one command per row:
#   python src/train.py -m experiment=ablation_cpu seed=0,1,2 model=m8p4 +gff=true cdl=cad
#   python src/train.py -m experiment=ablation_cpu seed=0,1,2 model=densefusion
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
claims:
  - {claim: DTTDNet beats DenseFusion, better: DTTDNet (M8P4 + GFF), than: DenseFusion}
