# DTTDNet variant m2p4: 2 modality-fusion layers, 4 point-wise fusion layers.
# Widths come from the schema (the paper's) and are shrunk by the scale preset (experiment=...).
# GFF is off unless the user appends it: `+gff=true`.
defaults:
  - model_schema
  - _self_

_target_: dttd.models.DTTDNet
num_points: ${data.num_points}
modality_layers: 2
pointwise_layers: 4
gff: ${oc.select:gff,false}
