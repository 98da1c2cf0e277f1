# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_04
seed: 773646016
n_drones: 31
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.434
motion:
  type: flocking
  speed_mps: 1.68
  min_speed_mps: 1.008
  max_speed_mps: 2.352
  max_accel_mps2: 4.2
camera:
  distance_m: 4.41
  azimuth_deg: -53.5
  elevation_deg: 11.1
background:
  type: sky
noise:
  sigma: 1.39
randomisation:
  lighting_gain:
  - 0.92
  - 1.16
  blur_sigma_px:
  - 0.0
  - 0.24
  drone_size_jitter: 0.12
  drone_colour_jitter: 12.9
