# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_07
seed: 1625998339
n_drones: 41
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.421
motion:
  type: flocking
  speed_mps: 2.11
  min_speed_mps: 1.266
  max_speed_mps: 2.954
  max_accel_mps2: 5.27
camera:
  distance_m: 4.04
  azimuth_deg: 133.8
  elevation_deg: 11.9
background:
  type: clouds
noise:
  sigma: 3.79
randomisation:
  lighting_gain:
  - 0.75
  - 1.24
  blur_sigma_px:
  - 0.0
  - 0.27
  drone_size_jitter: 0.14
  drone_colour_jitter: 20.4
