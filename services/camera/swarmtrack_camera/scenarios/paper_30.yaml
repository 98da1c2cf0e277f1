# As paper_10 with 30 flocking 30 cm quadcopters in a 2 m cube centred at the
# world origin, seen by a stereo rig 3 m from the cube centre, 800x800 at 25 fps.
# Fields and units: services/camera/swarmtrack_camera/sim/scenario.py. Omitted fields take defaults.
name: paper_30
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
camera: {distance_m: 3.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
background: {type: clouds, cloud_cover: 0.45}
noise: {sigma: 2.0}
