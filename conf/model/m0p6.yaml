# DTTDNet variant m0p6: 0 modality-fusion layers, 6 point-wise fusion layers.
# Widths: the constructor's (the paper's), shrunk by the scale preset's file
# model/scale/dttdnet/<experiment>.yaml. GFF is off unless the user appends it: `+gff=true`.
# The decoder is built only when a Chamfer loss uses it (cdl=none: no decoder).
defaults:
  - DTTDNet_schema          # every constructor argument a typed key (dttd.lit.config)
  - scale/dttdnet@_here_: ${experiment}
  - _self_

_target_: dttd.models.DTTDNet
num_points: ${data.num_points}
modality_layers: 0
pointwise_layers: 6
gff: ${oc.select:gff,false}
decoder: ${chamfer_on:${oc.select:cdl.reference,cad}}
