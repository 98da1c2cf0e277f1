# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_06
seed: 1762754900
n_drones: 47
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.548
motion:
  type: crisscross
  speed_mps: 2.6
camera:
  distance_m: 4.1
  azimuth_deg: -29.9
  elevation_deg: 39.8
background:
  type: clouds
noise:
  sigma: 1.25
randomisation:
  lighting_gain:
  - 0.71
  - 1.04
  blur_sigma_px:
  - 0.0
  - 0.06
  drone_size_jitter: 0.03
  drone_colour_jitter: 20.0
