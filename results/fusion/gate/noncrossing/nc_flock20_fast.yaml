background:
  cloud_cover: 0.45
  type: clouds
camera:
  azimuth_deg: 0
  baseline_m: 0.12
  distance_m: 3.5
  elevation_deg: 0
  fx: 600
  fy: 600
  height: 800
  width: 800
drone:
  size_m: 0.3
duration_s: 30
fps: 25
motion:
  type: flocking
  speed_mps: 1.2
  min_speed_mps: 0.6
  max_speed_mps: 1.8
n_drones: 20
name: nc_flock20_fast
noise:
  sigma: 2.0
rigs:
- rig_id: rig0
  azimuth_deg: -35
- rig_id: rig1
  azimuth_deg: 55
seed: 202
volume:
  centre:
  - 0.0
  - 0.0
  - 0.0
  size_m: 2.5
