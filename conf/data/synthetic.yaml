# Synthetic iPhone-LiDAR data in the DTTD-Mobile layout, generated on first use into
# ${data_dir}/synthetic-<config hash>/ and reused while the generator config is unchanged.
# Keys are DTTDDataModule's keyword arguments (src/dttd/data/datamodule.py).
_target_: dttd.data.datamodule.DTTDDataModule
source: synthetic
root: null                 # an existing generated tree to use as is; null = generate under data_dir
data_dir: ${paths.data_dir}
synthetic:                 # SyntheticConfig fields (dttd.data.synthetic); unlisted ones keep defaults
  num_train_frames: 1600
  num_val_frames: 150
  num_test_frames: 120
  width: 320
  height: 240
  seed: 0
  lidar:
    strength: 1.0          # the noise knob: depth-ADD ~0.01 m (YCB-like) .. ~0.25 m (DTTD-like)
generator_workers: 2
train_split: null          # null = config/{train,val,test}_data_list.txt
val_split: null
test_split: null
val_size: 100              # only used where a source has no val list
val_seed: 0
batch_size: 16
eval_batch_size: null      # null = batch_size
num_workers: 2
pin_memory: false
persistent_workers: true
num_points: 1000
crop_size: 160
num_model_points: 500
min_valid_pixels: 50
augment: true              # training split only
cache_crops: none          # none | lazy | preload (in-RAM decoded crops)
index_cache: true
mask_source: gt
symmetric_classes: null    # null = the dataset's (none for DTTD-Mobile)
seed: 0
drop_last: false
progress: true
