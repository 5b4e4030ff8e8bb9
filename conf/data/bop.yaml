# Any dataset in the BOP format (docs/BOP.md): the folder that holds models/ and the split
# folders (e.g. .../bop/ycbv). Set it with data.root=/path or BOP_ROOT. A split is a folder of
# scenes; poses, depth and models in mm are read as metres.
defaults:
  - default
  - _self_

source: bop
root: ${oc.env:BOP_ROOT,null}
train_split: train_pbr     # e.g. train_real, train_synt; the synthetic generator's BOP copy: train
val_split: null            # null: val_size frames of the test split (with its targets)
test_split: test
targets_file: auto         # the test split's targets: auto = <root>/test_targets_bop19.json
                           # where it exists; none = every annotated instance; or a path
symmetric_classes: null    # null = the objects with symmetries in models/models_info.json
