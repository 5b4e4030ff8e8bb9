# The DTTD-Mobile release. Set the root with data.root=/path or DTTD_MOBILE_ROOT.
defaults:
  - default
  - _self_

source: dttd_mobile
root: ${oc.env:DTTD_MOBILE_ROOT,null}
train_split: config/train_data_list.txt   # real + synthetic frames as released
val_split: null                           # no val list in the release: val_size test frames
test_split: config/test_data_list.txt
symmetric_classes: null                   # null = none (the release lists no symmetric object)
