# hd_far_30 through 4K cameras: 3840x2160, fx 2800 (the same field of view), a 20 cm baseline, the
# rig 12 m from a 4 m cube: a drone is about 70 px wide in a frame of 8.3 million pixels. What ROI
# mode is for, measured in docs/hd.md (issue 28).
# Fields and units: services/camera/swarmtrack_camera/sim/scenario.py. Omitted fields take defaults.
name: uhd_far_30
seed: 32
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
camera: {distance_m: 12.0, azimuth_deg: 0, elevation_deg: 0, width: 3840, height: 2160, fx: 2800, fy: 2800, baseline_m: 0.2}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
