# The paper's hard case: 10 drones shuttling on straight paths that cross through the centre of
# the 2 m cube, so they overlap in the images and swap places in depth. Rig and scene as paper_10.
name: crisscross_10
seed: 11
n_drones: 10
fps: 25
duration_s: 60
volume: {size_m: 2.0, centre: [0.0, 0.0, 0.0]}
drone: {size_m: 0.3}
motion:
  type: crisscross
  speed_mps: 0.6          # peak speed on the path (the common rate is set from it)
  speed_jitter: 0.2
  crossing_radius_m: 0.5  # every path passes within this distance of the centre
  max_elevation_deg: 30
camera: {distance_m: 3.0, azimuth_deg: 0, elevation_deg: 0, width: 800, height: 800, fx: 600, fy: 600, baseline_m: 0.12}
background: {type: clouds}
noise: {sigma: 2.0}
