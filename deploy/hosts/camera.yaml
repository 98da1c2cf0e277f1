# The camera host: the stereo rig (here the simulator) next to the first router.
host: camera
# Every session on this host (router and services): a lost host is seen in about 1 s, a returning
# link is back in under 1 s (ZENOH.md, "Several hosts"; zenoh defaults: 10 s and 4.5 s).
bus:
  lease_ms: 1000
  keep_alive: 4
  retry: {period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 1.5}
router:
  listen: [tcp/127.0.0.1:7447, tcp/10.213.0.1:7447]
  connect: []
  allow_remote: true
services:
  camera:
    scenario: paper_10
    seq_origin: clock   # a restarted camera goes on above the seqs already in the history
