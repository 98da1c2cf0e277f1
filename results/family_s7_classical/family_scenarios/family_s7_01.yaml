# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_01
seed: 147720473
n_drones: 45
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.952
motion:
  type: flocking
  speed_mps: 0.97
  min_speed_mps: 0.582
  max_speed_mps: 1.358
  max_accel_mps2: 3.0
camera:
  distance_m: 4.52
  azimuth_deg: -24.5
  elevation_deg: 22.6
background:
  type: buildings
  ground_z_m: -3.47
noise:
  sigma: 3.72
randomisation:
  lighting_gain:
  - 0.79
  - 1.1
  blur_sigma_px:
  - 0.0
  - 0.63
  drone_size_jitter: 0.05
  drone_colour_jitter: 0.9
