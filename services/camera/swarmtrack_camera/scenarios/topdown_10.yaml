# The paper's best viewing angle (90 deg inclination): the rig 3 m above the cube centre looking
# straight down at 10 drones over a textured ground plane.
name: topdown_10
seed: 12
n_drones: 10
motion: {type: flocking}
camera: {distance_m: 3.0, elevation_deg: 90}
background: {type: ground, ground_z_m: -3.0}
