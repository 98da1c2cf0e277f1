# paper_30 through HD cameras: 1920x1080, fx 1400, a 20 cm baseline, the rig 4 m from the cube
# centre (at 3 m the cube's near top corners leave the narrower vertical field of view). The
# real-time case of issue 28; 800x800 (paper_10) stays the default.
# Fields and units: services/camera/swarmtrack_camera/sim/scenario.py. Omitted fields take defaults.
name: hd_30
seed: 30
rig_id: rig0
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
camera: {distance_m: 4.0, azimuth_deg: 0, elevation_deg: 0, width: 1920, height: 1080, fx: 1400, fy: 1400, baseline_m: 0.2}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
