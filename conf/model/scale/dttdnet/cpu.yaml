# DTTDNet at the CPU preset (experiment=cpu): the paper's structure at reduced widths, plus the
# rotation recipe (docs/results/main_job_history.md, "What it learns and what not yet" and the
# recipe table; sweeps/main_job/rotation_recipe.yaml ablates each lever). Merged into `model` by every
# DTTDNet variant file; the variant's own keys win.
rgb_base_width: 8
psp_channels: 64
up_channels: [32, 32, 32]
d_rgb: 32
point_widths: [16, 32]
point_global_width: 128
point_code_dim: 32
decoder_widths: [64, 128]
modality_d_model: 32
modality_heads: 2
modality_ffn: 64
pointwise_d_model: 64
pointwise_heads: 4
pointwise_ffn: 64
head_widths: [64, 32, 32]
# CPU SDPA has no fused kernel with attention dropout: with it, each layer materialises its
# (2N, 2N) maps and a Bernoulli mask. At these widths the Bernoulli masks of the other
# dropouts are also a sizeable share of a step, and 8 epochs do not overfit: all off.
attention_dropout: 0.0
dropout: 0.0
rgb_dropout: [0.0, 0.0, 0.0]
rotation_repr: 6d          # continuous 6D rotation instead of the quaternion
center_points: true        # the geometry branch sees the points minus their median
decoder_init_scale: 0.03   # the reconstruction starts object-sized: no Chamfer-dominated start
symmetry_copies: 72        # symmetry head: pose up to the shape symmetries + which copy
head_context: true         # the pose heads also see the pooled features (a box's yaw is global)
head_norm: true            # standardise the heads' input per channel (a BatchNorm without affine)
copy_classifier: appearance  # the copy from a colour field fitted to the pixels (main_job_history)
copy_fit_pose: gt          # the field is fitted where the pixels lie under the ground truth
copy_points: 64            # points that vote for the copy (a marker's cap, a bottle's print)
copy_points_eval: 128      # at test time every point votes (the vote's cost matters less there)
copy_grid_size: 24         # the colour field as a table per object (models/colour_grid.py)
copy_ray_tolerance: 0.005  # a pixel whose depth is off the object votes where its ray meets it
