# Chamfer-distance loss supervised by CAD-model points in the object frame (the paper's choice).
defaults:
  - cdl_schema
  - _self_

reference: cad
weight: 0.3
