# DenseFusion (Wang et al., CVPR 2019), the paper's strongest baseline: dttd.models.DenseFusion.
# Widths: the constructor's (the official release's estimator), shrunk by the scale preset's
# file model/scale/densefusion/<experiment>.yaml. It has no reconstruction decoder, so the
# Chamfer loss is off (cdl=none). The iterative refiner: model.refine_iterations=K (0 = off, as
# in the paper's comparison); it trains once optim.refine_margin is reached.
defaults:
  - DenseFusion_schema      # every constructor argument a typed key (dttd.lit.config)
  - scale/densefusion@_here_: ${experiment}
  - override /cdl@_global_.cdl: none
  - _self_

_target_: dttd.models.DenseFusion
num_points: ${data.num_points}
