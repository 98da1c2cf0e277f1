# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_05
seed: 1327123625
n_drones: 32
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.201
motion:
  type: random_waypoints
  speed_mps: 1.78
  max_speed_mps: 2.314
  max_accel_mps2: 4.45
camera:
  distance_m: 3.9
  azimuth_deg: -32.2
  elevation_deg: 29.8
background:
  type: sky
noise:
  sigma: 3.27
randomisation:
  lighting_gain:
  - 0.79
  - 1.16
  blur_sigma_px:
  - 0.0
  - 0.3
  drone_size_jitter: 0.18
  drone_colour_jitter: 23.0
