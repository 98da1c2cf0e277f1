# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_00
seed: 1755663523
n_drones: 29
fps: 25.0
duration_s: 20.0
volume:
  size_m: 1.997
motion:
  type: crisscross
  speed_mps: 0.86
camera:
  distance_m: 4.31
  azimuth_deg: -67.7
  elevation_deg: 19.0
background:
  type: ground
  ground_z_m: -2.74
noise:
  sigma: 3.37
randomisation:
  lighting_gain:
  - 0.82
  - 1.16
  blur_sigma_px:
  - 0.0
  - 0.03
  drone_size_jitter: 0.15
  drone_colour_jitter: 13.5
