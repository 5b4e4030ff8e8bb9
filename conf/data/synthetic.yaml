# Synthetic iPhone-LiDAR data in the DTTD-Mobile layout, generated on first use into
# ${data_dir}/synthetic-<config hash>/ and reused while the generator config is unchanged.
defaults:
  - default
  - _self_

source: synthetic
root: null                 # an existing generated tree to use as is; null = generate under data_dir
synthetic:                 # SyntheticConfig fields (dttd.data.synthetic); unlisted ones keep defaults
  num_train_frames: 1600
  num_val_frames: 150
  num_test_frames: 120
  width: 320
  height: 240
  seed: 0
  lidar:
    strength: 1.0          # the noise knob: depth-ADD ~0.01 m (YCB-like) .. ~0.25 m (DTTD-like)
