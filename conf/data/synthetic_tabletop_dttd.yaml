# Tabletop scenes with DTTD-Mobile's depth error (the DTTD-like setting of the robustness
# study): data=synthetic_tabletop's objects and prints, seen the way a hand-held iPhone sees a
# table, so that the mechanisms that make the real LiDAR's error large act as they do there:
# - low camera elevations and a table that ends shortly behind the objects: the room (floor and
#   walls, metres away) shows right behind object borders, where the 256x192 depth bleeds;
# - markers standing on their end in most scenes: thin, tall, with the room behind them;
# - the depth map misaligned to the colour image by up to 2 LiDAR pixels (a moving phone);
# - dropouts on specular surfaces (cans, bottles, markers) besides dark and grazing ones.
# At lidar.strength 1 the mean depth-ADD matches DTTD-Mobile's 0.239 m within 0.03, markers
# worst (docs/results/cpu/noise_calibration.md; `python -m dttd.reports.calibrate`
# measures it, tests/data/test_synthetic_noise.py pins it). The strength scales every part.
defaults:
  - synthetic_tabletop
  - _self_

synthetic:
  camera_elevation_deg: [5.0, 35.0]
  table_back_margin_m: [0.0, 0.15]
  marker_standing_probability: 0.6
  lidar:
    misalignment_px: 2.0
    hole_specular_prob: 0.3
