"""The tracker's reorder window: seq order restored, gaps skipped after a bounded wait."""

from swarmtrack_tracker.reorder import ReorderBuffer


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
