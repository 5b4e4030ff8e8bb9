# DenseFusion at the tiny preset (experiment=tiny): minimal widths for tests and smoke runs.
rgb_base_width: 4
psp_bins: [1, 2]
psp_channels: 16
up_channels: [8, 8, 8]
d_rgb: 8
point_widths: [8, 8]
fusion_widths: [16, 16]
head_widths: [16, 8, 8]
