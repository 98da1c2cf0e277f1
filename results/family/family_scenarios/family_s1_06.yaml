# Member of the scenario family of seed 1 (`python -m swarmtrack_eval run --family N --family-seed 1`, swarmtrack_eval/family.py).
name: family_s1_06
seed: 712970002
n_drones: 39
fps: 25.0
duration_s: 20.0
volume:
  size_m: 2.221
motion:
  type: crisscross
  speed_mps: 2.52
camera:
  distance_m: 4.69
  azimuth_deg: 172.9
  elevation_deg: 1.1
background:
  type: sky
noise:
  sigma: 1.09
randomisation:
  lighting_gain:
  - 0.77
  - 1.03
  blur_sigma_px:
  - 0.0
  - 0.62
  drone_size_jitter: 0.11
  drone_colour_jitter: 17.2
