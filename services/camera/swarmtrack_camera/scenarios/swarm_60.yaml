# A bigger swarm at the paper's resolution: 60 flocking drones in a 4 m cube, 800x800 at 25 fps,
# the rig 6 m from the cube centre so the whole cube stays in view (its near face 4 m away).
# Fields and units: services/camera/swarmtrack_camera/sim/scenario.py. Omitted fields take defaults.
name: swarm_60
seed: 60
rig_id: rig0
n_drones: 60
fps: 25
duration_s: 60
volume: {size_m: 4.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion:
  type: flocking
  speed_mps: 0.6
  min_speed_mps: 0.3
  max_speed_mps: 1.0
camera: {distance_m: 6.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
