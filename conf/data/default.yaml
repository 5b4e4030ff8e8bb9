# What every data source shares; conf/data/<source>.yaml inherits it and sets its own keys.
# Keys are DTTDDataModule's keyword arguments (src/dttd/data/datamodule.py); the sources and
# their default split files, root variables and layouts are in src/dttd/data/sources.py.
_target_: dttd.data.datamodule.DTTDDataModule
source: ???                # synthetic | dttd_mobile | ycb_video | bop
root: null
data_dir: ${paths.data_dir}
synthetic: null            # the generator config (source=synthetic only)
generator_workers: 2
train_split: null          # null = the source's default split files
val_split: null            # null where the source has no val list: val_size test frames
test_split: null
val_size: 100              # only used where a source has no val list
val_frames: null           # validate on this many frames of the val split (fixed-seed subset); null: all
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
targets_file: null         # bop only: the test split's targets (conf/data/bop.yaml)
symmetric_classes: null    # null = the dataset's
seed: 0
drop_last: false
progress: true
extra_sets: {}             # {name: {synthetic: generator fields over this one's, train: bool}}:
                           # more synthetic sets, validated and tested beside the main split
split_label: null          # the main split's name in tables (null: "test")
