# hd_30 seen from afar: 30 drones in a 4 m cube, the HD rig (1920x1080, fx 1400, 20 cm baseline)
# 12 m from its centre, so a drone is about 35 px wide: small enough that a downscaled frame loses
# them and a frame is mostly empty sky. The region-of-interest case of issue 28.
# Fields and units: services/camera/swarmtrack_camera/sim/scenario.py. Omitted fields take defaults.
name: hd_far_30
seed: 31
rig_id: rig0
n_drones: 30
fps: 25
duration_s: 60
volume: {size_m: 4.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion:
  type: flocking
  speed_mps: 0.6
  min_speed_mps: 0.3
  max_speed_mps: 1.0
camera: {distance_m: 12.0, azimuth_deg: 0, elevation_deg: 0, width: 1920, height: 1080, fx: 1400, fy: 1400, baseline_m: 0.2}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
