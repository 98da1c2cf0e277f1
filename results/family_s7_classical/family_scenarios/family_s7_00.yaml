# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_00
seed: 1545052023
n_drones: 48
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.389
motion:
  type: crisscross
  speed_mps: 2.44
camera:
  distance_m: 3.77
  azimuth_deg: -71.9
  elevation_deg: 39.3
background:
  type: ground
  ground_z_m: -1.7
noise:
  sigma: 2.34
randomisation:
  lighting_gain:
  - 0.95
  - 1.24
  blur_sigma_px:
  - 0.0
  - 0.56
  drone_size_jitter: 0.06
  drone_colour_jitter: 7.0
