# YCB-Video. Set the root with data.root=/path or YCB_VIDEO_ROOT.
defaults:
  - default
  - _self_

source: ycb_video
root: ${oc.env:YCB_VIDEO_ROOT,null}
train_split: image_sets/train.txt   # a DenseFusion-style list (data/..., data_syn/...) works too
val_split: null                     # val_size keyframes, ground-truth masks
test_split: image_sets/keyframe.txt
mask_source: posecnn                # the standard test protocol; gt for ground-truth masks
symmetric_classes: null             # null = 024_bowl, 036_wood_block, 051/052 clamps, 061_foam_brick
