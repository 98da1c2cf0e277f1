# The fusion host: every rig's points into one world track set (rig id "world"), and the API that
# serves it (?rig=world) with its history. Its router connects to each camera host's.
host: fusion
bus:
  lease_ms: 1000
  keep_alive: 4
  retry: {period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 1.5}
router:
  listen: [tcp/127.0.0.1:7447, tcp/10.213.0.23:7447]
  connect: [tcp/10.213.0.21:7447, tcp/10.213.0.22:7447]
  allow_remote: true
services:
  fusion:
    rigs: [rig0, rig1]
  api:
    rigs: [rig0, rig1, world]
    db_path: swarmtrack-history.sqlite3
