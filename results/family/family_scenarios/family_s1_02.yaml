# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_02
seed: 1913755782
n_drones: 36
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.443
motion:
  type: random_waypoints
  speed_mps: 1.55
  max_speed_mps: 2.015
  max_accel_mps2: 3.88
camera:
  distance_m: 3.96
  azimuth_deg: 115.9
  elevation_deg: 2.2
background:
  type: clouds
noise:
  sigma: 2.0
randomisation:
  lighting_gain:
  - 0.96
  - 1.2
  blur_sigma_px:
  - 0.0
  - 0.25
  drone_size_jitter: 0.1
  drone_colour_jitter: 24.7
