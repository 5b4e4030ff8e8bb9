# DenseFusion at the CPU preset (experiment=cpu): the release's structure at reduced widths,
# chosen so that a training step costs what DTTDNet's m2p1 costs at this preset (the main job
# is time-limited: the same minutes buy both the same number of steps; measured with
# benchmarks/bench_models.py), and the same rotation recipe as DTTDNet's CPU preset.
rgb_base_width: 8
psp_channels: 64
up_channels: [32, 32, 32]
rgb_dropout: [0.0, 0.0, 0.0]
d_rgb: 32
point_widths: [32, 64]
fusion_widths: [128, 512]
head_widths: [128, 64, 32]
rotation_repr: 6d
center_points: true
symmetry_copies: 72
# The iterative refiner (only built with model.refine_iterations > 0; off by default, as in the
# paper's comparison), shrunk like the estimator.
refine_point_widths: [32, 64]
refine_fusion_widths: [128, 256]
refine_head_widths: [128, 64]
