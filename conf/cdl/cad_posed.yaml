# Chamfer-distance loss supervised by CAD-model points under the ground-truth pose (a clean version of the observed surface).
defaults:
  - cdl_schema
  - _self_

reference: cad_posed
weight: 0.3
