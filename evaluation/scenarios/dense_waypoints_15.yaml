# Issue 12 (identities in dense swarms): 15 drones on random waypoints at 2-3 m/s in the 2 m cube.
# Not part of the paper's sweeps; used by benchmarks/identity_study.py (seeds are overridden there).
name: dense_waypoints_15
seed: 101
n_drones: 15
fps: 25.0
duration_s: 12.0
motion:
  type: random_waypoints
  speed_mps: 2.5
  speed_jitter: 0.2
  max_speed_mps: 3.0
  max_accel_mps2: 6.0
