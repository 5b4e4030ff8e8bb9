# DTTDNet at the tiny preset (experiment=tiny): minimal widths for tests and smoke runs.
rgb_base_width: 4
psp_bins: [1, 2]
psp_channels: 16
up_channels: [8, 8, 8]
d_rgb: 8
point_widths: [8, 8]
point_global_width: 16
point_code_dim: 8
decoder_widths: [16, 16]
modality_d_model: 8
modality_heads: 2
modality_ffn: 16
pointwise_d_model: 16
pointwise_heads: 2
pointwise_ffn: 16
head_widths: [16, 8, 8]
