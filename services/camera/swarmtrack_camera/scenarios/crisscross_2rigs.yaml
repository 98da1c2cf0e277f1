# crisscross_10 seen by two rigs at 90 degrees: where drones pass in front of each other along one
# rig's line of sight, the other sees them side by side. Fields: sim/scenario.py (``rigs``).
name: crisscross_2rigs
seed: 11
n_drones: 10
fps: 25
duration_s: 60
volume: {size_m: 2.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion:
  type: crisscross
  speed_mps: 0.6
  speed_jitter: 0.2
  crossing_radius_m: 0.5
  max_elevation_deg: 30
camera: {distance_m: 3.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
rigs:
  - {rig_id: rig0, azimuth_deg: 0}
  - {rig_id: rig1, azimuth_deg: 90}
background: {type: clouds}
noise: {sigma: 2.0}
