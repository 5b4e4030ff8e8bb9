# The main job's data (the default): the paper's setting. Training frames are the DTTD-like
# tabletop scenes (data=synthetic_tabletop_dttd: low hand-held views, the room behind the
# objects, depth-to-colour misalignment, specular dropouts) at a noise strength drawn per frame
# from 0 (clean depth) to 2 (mean depth-ADD about 0.41 m, beyond DTTD-Mobile's 0.239 m), plus the
# higher, cleaner views of data=synthetic_tabletop (mean depth-ADD 0.05 m). Two test splits,
# validated and tested side by side in one run:
# - dttd_level (the main split, which picks the best checkpoint): the DTTD-like scenes at
#   strength 1, mean depth-ADD 0.248 m;
# - low_noise: data=synthetic_tabletop's own validation and test frames (the same frames).
# Why a mix rather than one level: docs/results/main_job.md, "The data and why".
defaults:
  - synthetic_tabletop_dttd
  - _self_

split_label: dttd_level
synthetic:
  train_strength_range: [0.0, 2.0]
extra_sets:
  low_noise:
    train: true
    synthetic:              # over the fields above: back to data=synthetic_tabletop's scenes
      camera_elevation_deg: [25.0, 65.0]
      table_back_margin_m: null
      marker_standing_probability: 0.0
      train_strength_range: null
      lidar:
        misalignment_px: 0.75
        hole_specular_prob: 0.0
