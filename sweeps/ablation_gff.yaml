# Paper table "GFF": M8P4 with and without geometric feature filtering (docs/REFERENCE.md section 5).
# Run with reuse of finished jobs:   make ablation   |   python -m dttd.reports run ablation_gff
# Or as a plain Hydra multirun, one command per row (no deduplication across tables):
#   python src/train.py -m experiment=ablation_cpu model=m8p4 cdl=cad seed=0,1
#   python src/train.py -m experiment=ablation_cpu model=m8p4 cdl=cad seed=0,1,2 +gff=true
# (`python -m dttd.reports multirun ablation_gff --scale paper` prints them for another scale.)
name: ablation_gff
title: "GFF ablation: M8P4 with and without geometric feature filtering"
published: gff            # table in dttd.reports.published
per_object: true          # also write the per-object table (paper Table 2 layout)
overrides:                # every job; a comma list sweeps, as in `-m`
  - model=m8p4
  - cdl=cad
  - seed=0,1,2
rows:
  - label: M8P4
    published: M8P4
    overrides: []
  - label: M8P4 + GFF
    published: M8P4 + GFF
    overrides: [+gff=true]
claims:
  - {claim: GFF improves M8P4, better: M8P4 + GFF, than: M8P4}
