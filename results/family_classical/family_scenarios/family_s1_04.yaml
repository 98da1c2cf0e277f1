# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_04
seed: 507600060
n_drones: 34
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.152
motion:
  type: flocking
  speed_mps: 2.81
  min_speed_mps: 1.686
  max_speed_mps: 3.934
  max_accel_mps2: 7.03
camera:
  distance_m: 3.92
  azimuth_deg: 121.0
  elevation_deg: 44.6
background:
  type: clouds
noise:
  sigma: 1.05
randomisation:
  lighting_gain:
  - 0.85
  - 1.0
  blur_sigma_px:
  - 0.0
  - 0.26
  drone_size_jitter: 0.06
  drone_colour_jitter: 15.3
