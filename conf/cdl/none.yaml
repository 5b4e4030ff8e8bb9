# No Chamfer-distance loss (the decoder is not trained).
defaults:
  - cdl_schema
  - _self_

reference: none
weight: 0.0
