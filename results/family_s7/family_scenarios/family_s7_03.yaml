# Member of the scenario family of seed 7 (`python -m swarmtrack_eval run --family N --family-seed 7`, swarmtrack_eval/family.py).
name: family_s7_03
seed: 1948278063
n_drones: 39
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.236
motion:
  type: crisscross
  speed_mps: 1.08
camera:
  distance_m: 4.45
  azimuth_deg: -34.1
  elevation_deg: 36.2
background:
  type: buildings
  ground_z_m: -3.09
noise:
  sigma: 1.49
randomisation:
  lighting_gain:
  - 0.83
  - 1.27
  blur_sigma_px:
  - 0.0
  - 1.14
  drone_size_jitter: 0.07
  drone_colour_jitter: 5.0
