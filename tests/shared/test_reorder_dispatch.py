"""Pure logic: reordering by seq, and routing frames to exactly one worker."""

from swarmtrack_camera.dispatch import Dispatcher
from swarmtrack_shared.reorder import ReorderBuffer


def test_reorder_restores_order_and_skips_gaps_after_timeout():
    buf = ReorderBuffer(window=4, timeout_s=0.5)
    assert buf.push(0, "a", 0.0) == ["a"]
    assert buf.push(2, "c", 0.1) == []  # 1 missing: hold
    assert buf.push(1, "b", 0.2) == ["b", "c"]
    assert buf.push(4, "e", 0.3) == []
    assert buf.poll(0.9) == ["e"]  # 3 never came: given up after the timeout
    assert buf.skipped == 1
    assert buf.push(3, "d", 1.0) == [] and buf.late == 1  # too late: time must not run backwards


def test_reorder_window_bounds_the_wait():
    buf = ReorderBuffer(window=2, timeout_s=100.0)
    buf.push(0, 0, 0.0)
    assert buf.push(2, 2, 0.0) == [] and buf.push(3, 3, 0.0) == []
    assert buf.push(4, 4, 0.0) == [2, 3, 4]  # window overflow releases despite the gap at 1


def test_dispatch_each_frame_to_one_worker_evenly():
    d = Dispatcher(max_in_flight=2)
    d.worker_joined("a")
    d.worker_joined("b")
    chosen = []
    for seq in range(10):
        w = d.choose(seq, now=seq * 0.04)
        chosen.append(w)
        assert d.acknowledged(w, seq)
    assert chosen.count("a") == 5 and chosen.count("b") == 5


def test_dispatch_prefers_idle_worker_and_drops_when_all_busy():
    d = Dispatcher(max_in_flight=1)
    d.worker_joined("slow")
    d.worker_joined("fast")
    first, second = d.choose(0, 0.0), d.choose(1, 0.0)
    assert {first, second} == {"slow", "fast"}
    assert d.choose(2, 0.0) is None  # both hold a frame
    d.acknowledged("fast", 0 if first == "fast" else 1)
    assert d.choose(3, 0.0) == "fast"


def test_dispatch_worker_leaving_reports_frames_in_flight_and_expiry():
    d = Dispatcher(max_in_flight=3, ack_timeout_s=1.0)
    d.worker_joined("a")
    d.choose(0, 0.0)
    d.choose(1, 0.0)
    assert d.worker_left("a") == [0, 1]
    assert d.choose(2, 0.0) is None
    d.worker_joined("b")
    d.choose(3, 0.0)
    assert d.choose(4, 5.0) == "b" and d.expired == 1  # frame 3 never acknowledged
    assert not d.acknowledged("b", 3)


def test_inbox_bounds_total_weight_and_counts_what_it_drops():
    from swarmtrack_shared.bus import Counters, Inbox

    counters = Counters()
    inbox = Inbox(10, counters, "rows", weight=len)
    for item in (["a"] * 4, ["b"] * 4, ["c"] * 4):  # 12 > 10: the oldest message goes
        inbox.put(item)
    assert counters.get("rows.dropped") == 1 and len(inbox) == 2
    assert inbox.get(0.0) == ["b"] * 4 and inbox.get(0.0) == ["c"] * 4 and inbox.get(0.0) is None
