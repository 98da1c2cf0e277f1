# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_07
seed: 1684191445
n_drones: 12
fps: 25.0
duration_s: 20.0
volume:
  size_m: 1.893
motion:
  type: flocking
  speed_mps: 1.63
  min_speed_mps: 0.978
  max_speed_mps: 2.282
  max_accel_mps2: 4.07
camera:
  distance_m: 3.52
  azimuth_deg: 15.0
  elevation_deg: 21.8
background:
  type: sky
noise:
  sigma: 1.44
randomisation:
  lighting_gain:
  - 0.86
  - 1.15
  blur_sigma_px:
  - 0.0
  - 1.04
  drone_size_jitter: 0.16
  drone_colour_jitter: 14.6
