# Chamfer-distance loss supervised by the observed LiDAR points.
defaults:
  - cdl_schema
  - _self_

reference: depth
weight: 0.3
