# A varied-look run for detector training data: 20 random-waypoint drones in front of buildings,
# the rig raised 20 deg, with per-run lighting, blur and per-drone size/colour spread.
name: randomised_buildings_20
seed: 21
n_drones: 20
motion: {type: random_waypoints, speed_mps: 0.6}
camera: {distance_m: 3.5, azimuth_deg: 30, elevation_deg: 20}
background: {type: buildings, ground_z_m: -2.0}
noise: {sigma: 3.0}
randomisation:
  lighting_gain: [0.7, 1.2]
  blur_sigma_px: [0.0, 1.0]
  drone_size_jitter: 0.15
  drone_colour_jitter: 20
