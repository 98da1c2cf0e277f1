# Camera host of rig1 (two rigs at 90 degrees on one swarm, the bundled crisscross_2rigs): its
# camera (here the simulator), a detector and the triangulator, which maps the rig's points into
# the world frame with the rig's pose. The fusion host connects to this router.
host: rig1
# Every session on this host (router and services): a lost host is seen in about 1 s, a returning
# link is back in under 1 s (ZENOH.md, "Several hosts"; zenoh defaults: 10 s and 4.5 s).
bus:
  lease_ms: 1000
  keep_alive: 4
  retry: {period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 1.5}
router:
  listen: [tcp/127.0.0.1:7447, tcp/10.213.0.22:7447]
  connect: []
  allow_remote: true
services:
  camera:
    scenario: crisscross_2rigs
    scenario_rig: rig1
    seq_origin: clock
    # Simulated rigs agree on capture times only if they agree on the scenario's t = 0: give every
    # rig host the same epoch (--set camera.frame_clock_epoch_s=...). Real cameras stamp frames
    # with their own (synchronised) clocks and need none.
  detector:
    rig_id: rig1
  triangulator:
    rig_id: rig1
