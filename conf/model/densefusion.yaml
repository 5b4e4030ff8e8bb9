# DenseFusion (Wang et al., CVPR 2019), the paper's strongest baseline: dttd.models.DenseFusion.
# Widths: the constructor's (the official release's estimator), shrunk by the scale preset's
# file model/scale/densefusion/<experiment>.yaml. It has no reconstruction decoder, so the
# Chamfer loss is off (cdl=none); the iterative refiner is not built.
defaults:
  - DenseFusion_schema      # every constructor argument a typed key (dttd.lit.config)
  - optional scale/densefusion@_here_: ${experiment}
  - override /cdl@_global_.cdl: none
  - _self_

_target_: dttd.models.DenseFusion
num_points: ${data.num_points}
