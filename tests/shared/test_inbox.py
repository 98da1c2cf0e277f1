"""The bounded, counted inbox every service reads from."""


def test_inbox_bounds_total_weight_and_counts_what_it_drops():
    from swarmtrack_shared.bus import Counters, Inbox

    counters = Counters()
    inbox = Inbox(10, counters, "rows", weight=len)
    for item in (["a"] * 4, ["b"] * 4, ["c"] * 4):  # 12 > 10: the oldest message goes
        inbox.put(item)
    assert counters.get("rows.dropped") == 1 and len(inbox) == 2
    assert inbox.get(0.0) == ["b"] * 4 and inbox.get(0.0) == ["c"] * 4 and inbox.get(0.0) is None
