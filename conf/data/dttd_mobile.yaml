# The DTTD-Mobile release. Set the root with data.root=/path or DTTD_MOBILE_ROOT.
# Keys are DTTDDataModule's keyword arguments (src/dttd/data/datamodule.py).
_target_: dttd.data.datamodule.DTTDDataModule
source: dttd_mobile
root: ${oc.env:DTTD_MOBILE_ROOT,null}
data_dir: ${paths.data_dir}
synthetic: null
generator_workers: 2
train_split: config/train_data_list.txt   # real + synthetic frames as released
val_split: null                           # no val list in the release: val_size test frames
test_split: config/test_data_list.txt
val_size: 100
val_seed: 0
batch_size: 16
eval_batch_size: null
num_workers: 2
pin_memory: false
persistent_workers: true
num_points: 1000
crop_size: 160
num_model_points: 500
min_valid_pixels: 50
augment: true
cache_crops: none
index_cache: true
mask_source: gt
symmetric_classes: null
seed: 0
drop_last: false
progress: true
