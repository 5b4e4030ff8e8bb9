# YCB-Video. Set the root with data.root=/path or YCB_VIDEO_ROOT.
# Keys are DTTDDataModule's keyword arguments (src/dttd/data/datamodule.py).
_target_: dttd.data.datamodule.DTTDDataModule
source: ycb_video
root: ${oc.env:YCB_VIDEO_ROOT,null}
data_dir: ${paths.data_dir}
synthetic: null
generator_workers: 2
train_split: image_sets/train.txt   # a DenseFusion-style list (data/..., data_syn/...) works too
val_split: null                     # val_size keyframes, ground-truth masks
test_split: image_sets/keyframe.txt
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
mask_source: posecnn                # the standard test protocol; gt for ground-truth masks
symmetric_classes: null             # null = 024_bowl, 036_wood_block, 051/052 clamps, 061_foam_brick
seed: 0
drop_last: false
progress: true
