# The main job's data (the default): synthetic tabletop scenes, as DTTD-Mobile's real captures
# are. Every frame is a table with the camera looking down on it; groceries stand on their base
# (markers lie on their side) at a random yaw, and every side of an object is printed
# differently, so the colour image shows the orientation. Everything else (sizes, LiDAR
# noise, seed) is `data=synthetic`'s.
# `data=synthetic` is the broader mix that the CPU ablation sweeps (experiment=ablation_cpu) were
# measured on: 60% tables with objects resting on any face, 40% objects floating in uniformly
# random orientations, and prints that repeat around objects (several orientations look alike).
# On that mix the CPU preset's 8 epochs do not learn rotation at all
# (docs/results/main_job_history.md).
defaults:
  - synthetic
  - _self_

synthetic:
  table_probability: 1.0
  resting_pose: upright
  texture_style: distinct
