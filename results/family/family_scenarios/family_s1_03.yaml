# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_03
seed: 485948987
n_drones: 28
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.492
motion:
  type: crisscross
  speed_mps: 1.64
camera:
  distance_m: 5.31
  azimuth_deg: 121.3
  elevation_deg: 4.3
background:
  type: sky
noise:
  sigma: 2.4
randomisation:
  lighting_gain:
  - 0.88
  - 1.18
  blur_sigma_px:
  - 0.0
  - 0.26
  drone_size_jitter: 0.16
  drone_colour_jitter: 18.2
