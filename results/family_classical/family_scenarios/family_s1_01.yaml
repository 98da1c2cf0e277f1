# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_01
seed: 345984053
n_drones: 31
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.208
motion:
  type: flocking
  speed_mps: 1.77
  min_speed_mps: 1.062
  max_speed_mps: 2.478
  max_accel_mps2: 4.42
camera:
  distance_m: 3.38
  azimuth_deg: 109.5
  elevation_deg: 0.8
background:
  type: clouds
noise:
  sigma: 1.88
randomisation:
  lighting_gain:
  - 0.83
  - 1.29
  blur_sigma_px:
  - 0.0
  - 0.98
  drone_size_jitter: 0.06
  drone_colour_jitter: 14.7
