# 30 drones over a larger, 4 m cube, four rigs around it (6 m from the centre, every 90 degrees):
# no one rig resolves the whole swarm in depth at that range.
name: four_rigs_30
seed: 430
n_drones: 30
fps: 25
duration_s: 60
volume: {size_m: 4.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion: {type: flocking, speed_mps: 0.8, min_speed_mps: 0.4, max_speed_mps: 1.4}
camera: {distance_m: 6.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
rigs:
  - {rig_id: rig0, azimuth_deg: 0}
  - {rig_id: rig1, azimuth_deg: 90}
  - {rig_id: rig2, azimuth_deg: 180}
  - {rig_id: rig3, azimuth_deg: 270}
background: {type: clouds}
noise: {sigma: 2.0}
