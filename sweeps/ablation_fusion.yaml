# Paper table "fusion layers": mXpY = X modality-fusion and Y point-wise-fusion layers
# (docs/REFERENCE.md section 5). As in the paper, without GFF (its m8p4 row is the GFF table's M8P4 row,
# so that job is shared with ablation_gff); CDL on the CAD model.
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run ablation_fusion
# Or as a plain Hydra multirun:
#   python src/train.py -m experiment=ablation_cpu cdl=cad seed=0,1,2 model=m2p1,m2p2,m2p4,m4p2,m8p4
name: ablation_fusion
title: "Fusion ablation: modality-fusion (m) and point-wise-fusion (p) layer counts"
published: fusion
per_object: true
overrides:
  - cdl=cad
  - seed=0,1,2
rows:
  - {label: m2p1, published: m2p1, overrides: [model=m2p1]}
  - {label: m2p2, published: m2p2, overrides: [model=m2p2]}
  - {label: m2p4, published: m2p4, overrides: [model=m2p4]}
  - {label: m4p2, published: m4p2, overrides: [model=m4p2]}
  - {label: m8p4, published: m8p4, overrides: [model=m8p4]}
claims:
  - {claim: more fusion layers (m8p4) beat the fewest (m2p1), better: m8p4, than: m2p1}
