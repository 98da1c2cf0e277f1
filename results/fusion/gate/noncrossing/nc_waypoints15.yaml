background:
  cloud_cover: 0.45
  type: clouds
camera:
  azimuth_deg: 0
  baseline_m: 0.12
  distance_m: 3.0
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
  type: random_waypoints
  speed_mps: 1.5
  speed_jitter: 0.2
  max_speed_mps: 2.0
  max_accel_mps2: 4.0
n_drones: 15
name: nc_waypoints15
noise:
  sigma: 2.0
rigs:
- rig_id: rig0
  azimuth_deg: 60
- rig_id: rig1
  azimuth_deg: 150
seed: 203
volume:
  centre:
  - 0.0
  - 0.0
  - 0.0
  size_m: 2.0
