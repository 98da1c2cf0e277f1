"""A history subscriber cut off from a publisher it can still query repairs itself (issue 13, case b).

Guards against what tests/hosts saw after a partition healed: the publisher's router had lost the
subscriber's declaration, so no live sample and no heartbeat arrived again (zenoh's own recovery
never started), while the publisher's cache queryable still answered. Here the loss is made on
purpose: the samples go into the publisher's cache without being put on the bus.
"""

from __future__ import annotations

import logging
import threading
import time

from swarmtrack_shared import keys
from swarmtrack_shared.bus import Counters, declare_cached_publisher, subscribe_decoded, wait_for
from swarmtrack_shared.testing import client_session, local_router

KEY = keys.tracks("rig0")


def test_a_subscriber_whose_route_was_lost_resubscribes_and_fetches_the_gap(caplog):
    received: list[bytes] = []
    counters = Counters()
    with local_router() as router, client_session(router) as pub_session, client_session(router) as sub_session:
        pub = declare_cached_publisher(pub_session, KEY, cache_samples=100)
        for i in range(3):
            pub.put(f"live {i}".encode())
        sub = subscribe_decoded(sub_session, KEY, lambda p, a: p, received.append, counters,
                                logging.getLogger("test"), "tracks", history=100)
        try:
            assert wait_for(lambda: b"live 2" in received, 10.0), received
            pub.put(b"live 3")
            assert wait_for(lambda: b"live 3" in received, 5.0)
            time.sleep(3.0)  # silent: the newest sample it is told of is one it has, so nothing happens
            assert counters.get("tracks.resubscribed") == 0
            # Lost on the way, at 25 a second as the tracker publishes: in the cache, never
            # delivered live (so each ask finds another newest sample missing).
            stop_losing = threading.Event()

            def lose() -> None:
                i = 0
                while not stop_losing.wait(0.04):
                    with pub._lock:
                        pub._recent.append((f"lost {i}".encode(), None))
                    i += 1
            loser = threading.Thread(target=lose, daemon=True)
            started = time.monotonic()
            loser.start()
            try:
                assert wait_for(lambda: counters.get("tracks.resubscribed") == 1, 10.0), "never resubscribed"
            finally:
                stop_losing.set()
                loser.join()
            repaired = time.monotonic() - started
            with pub._lock:
                lost = [p for p, _ in pub._recent if p.startswith(b"lost")]
            print(f"\nresubscribed {repaired:.1f} s after the loss began (silence 2 s, then 2 s more)")
            assert counters.get("tracks.resubscribed") == 1 and "subscribing anew" in caplog.text
            # The gap, from the cache (but the last few, lost after the fetch: the next repair's).
            assert wait_for(lambda: all(p in received for p in lost[:-5]), 5.0)
            pub.put(b"live 4")  # the new declaration carries live samples
            assert wait_for(lambda: b"live 4" in received, 5.0)
        finally:
            sub.undeclare()
            pub.undeclare()
