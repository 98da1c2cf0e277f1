# Issue 12: 40 drones flocking (boids) in a 2.5 m cube before buildings, the rig 3.5 m away.
name: dense_flocking_40
seed: 103
n_drones: 40
fps: 25.0
duration_s: 12.0
volume:
  size_m: 2.5
motion:
  type: flocking
camera:
  distance_m: 3.5
  azimuth_deg: -15.0
  elevation_deg: 5.0
background:
  type: buildings
