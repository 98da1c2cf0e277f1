# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_02
seed: 1926397676
n_drones: 21
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.033
motion:
  type: random_waypoints
  speed_mps: 2.83
  max_speed_mps: 3.679
  max_accel_mps2: 7.08
camera:
  distance_m: 3.96
  azimuth_deg: -90.1
  elevation_deg: 12.6
background:
  type: clouds
noise:
  sigma: 3.74
randomisation:
  lighting_gain:
  - 0.82
  - 1.02
  blur_sigma_px:
  - 0.0
  - 0.93
  drone_size_jitter: 0.01
  drone_colour_jitter: 4.5
