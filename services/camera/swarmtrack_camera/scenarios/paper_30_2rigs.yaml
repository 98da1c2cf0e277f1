# paper_30 seen by two rigs at 90 degrees, each 3 m from the cube centre (the paper's distance).
name: paper_30_2rigs
seed: 30
n_drones: 30
fps: 25
duration_s: 60
volume: {size_m: 2.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion:
  type: flocking
  speed_mps: 0.6
  min_speed_mps: 0.3
  max_speed_mps: 1.0
camera: {distance_m: 3.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
rigs:
  - {rig_id: rig0, azimuth_deg: 0}
  - {rig_id: rig1, azimuth_deg: 90}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
