# Issue 12: 30 drones crisscrossing in a 2.5 m cube, the rig 3.5 m away at 20 deg azimuth and
# 10 deg elevation, over a ground background.
name: dense_crisscross_30
seed: 102
n_drones: 30
fps: 25.0
duration_s: 12.0
volume:
  size_m: 2.5
motion:
  type: crisscross
camera:
  distance_m: 3.5
  azimuth_deg: 20.0
  elevation_deg: 10.0
background:
  type: ground
