# Low-noise tabletop scenes (the main job's second training set and its low_noise split), as
# DTTD-Mobile's real captures are. Every frame is a table with the camera looking down on it; groceries stand on their base
# (markers lie on their side) at a random yaw, and every side of an object is printed
# differently, so the colour image shows the orientation. Everything else (sizes, LiDAR
# noise, seed) is `data=synthetic`'s.
# `data=synthetic` is the broader mix: 60 % tables with objects resting on any face, 40 % objects
# floating in uniformly random orientations, and prints that repeat around objects (several
# orientations look alike, so the rotation is not learnable from the print there:
# docs/results/main_job_history.md).
defaults:
  - synthetic
  - _self_

synthetic:
  table_probability: 1.0
  resting_pose: upright
  texture_style: distinct
