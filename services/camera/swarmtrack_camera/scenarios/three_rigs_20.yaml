# 20 flocking drones in the paper's 2 m cube, three rigs around it 120 degrees apart, one looking
# up from below the swarm's middle.
name: three_rigs_20
seed: 320
n_drones: 20
fps: 25
duration_s: 60
volume: {size_m: 2.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion: {type: flocking, speed_mps: 0.6, min_speed_mps: 0.3, max_speed_mps: 1.0}
camera: {distance_m: 3.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
rigs:
  - {rig_id: rig0, azimuth_deg: 0}
  - {rig_id: rig1, azimuth_deg: 120, elevation_deg: -15}
  - {rig_id: rig2, azimuth_deg: 240}
background: {type: clouds}
noise: {sigma: 2.0}
