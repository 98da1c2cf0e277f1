# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_05
seed: 1347081319
n_drones: 43
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.292
motion:
  type: random_waypoints
  speed_mps: 2.67
  max_speed_mps: 3.471
  max_accel_mps2: 6.67
camera:
  distance_m: 3.92
  azimuth_deg: 25.4
  elevation_deg: 2.4
background:
  type: clouds
noise:
  sigma: 3.49
randomisation:
  lighting_gain:
  - 0.96
  - 1.28
  blur_sigma_px:
  - 0.0
  - 1.04
  drone_size_jitter: 0.12
  drone_colour_jitter: 24.7
