"""The tracker's reorder window: seq order restored, gaps skipped after a bounded wait."""

from swarmtrack_tracker.reorder import ReorderBuffer


def test_reorder_restores_order_and_skips_gaps_after_timeout():
    buf = ReorderBuffer(window=4, timeout_s=0.5)
    assert buf.push(0, "a", 0.0) == []  # the first seq is not known: an earlier one may come
    assert buf.poll(0.5) == ["a"]
    assert buf.push(2, "c", 0.6) == []  # 1 missing: hold
    assert buf.push(1, "b", 0.7) == ["b", "c"]
    assert buf.push(4, "e", 0.8) == []
    assert buf.poll(1.4) == ["e"]  # 3 never came: given up after the timeout
    assert buf.skipped == 1
    assert buf.push(3, "d", 1.0) == [] and buf.late == 1  # too late: time must not run backwards


def test_reorder_window_bounds_the_wait():
    buf = ReorderBuffer(window=2, timeout_s=100.0)
    assert buf.push(0, 0, 0.0) == [] and buf.push(1, 1, 0.0) == []
    assert buf.push(2, 2, 0.0) == [0, 1, 2]  # the window overflows: the first seq is taken as known
    assert buf.push(4, 4, 0.0) == [] and buf.push(5, 5, 0.0) == []
    assert buf.push(6, 6, 0.0) == [4, 5, 6]  # window overflow releases despite the gap at 3


def test_a_first_result_that_comes_second_is_not_lost():
    """Two detectors share the stream: frame 1's result can come before frame 0's. The buffer used
    to release the first arrival at once, so frame 0 came late and was dropped (seen with two
    detectors, lossless, on a loaded 2-core box: 199 of 200 frames tracked, reorder.late 1)."""
    buf = ReorderBuffer(window=8, timeout_s=0.25)
    assert buf.push(1, "b", 0.0) == []
    assert buf.push(0, "a", 0.1) == []
    assert buf.poll(0.25) == ["a", "b"]  # after the timeout of the first arrival, in order
    assert buf.late == 0 and buf.skipped == 0


def test_a_seq_announced_gone_is_passed_at_once():
    """Guards the latency of dropped frames: the camera says seq 1 was never sent, so 2 must not
    wait the timeout for it (the old buffer held it for timeout_s)."""
    buf = ReorderBuffer(window=4, timeout_s=0.5)
    assert buf.push(0, "a", 0.0) == [] and buf.poll(0.5) == ["a"]  # the timeout set the start
    buf.timeout_s = 100.0
    assert buf.gone(1, 0.01) == []
    assert buf.push(2, "c", 0.02) == ["c"]
    assert buf.gone_skipped == 1 and buf.skipped == 0
    assert buf.push(4, "e", 0.03) == []  # 3 may still come: hold
    assert buf.gone(3, 0.04) == ["e"]  # announced after 4 arrived: released then
    assert buf.gone(2, 0.05) == [] and buf.gone(0, 0.05) == []  # already past: ignored
    assert buf.gone(6, 0.06) == [] and buf.gone(7, 0.06) == []  # ahead of time: remembered
    assert buf.push(5, "f", 0.07) == ["f"] and buf.push(8, "i", 0.08) == ["i"]
    assert buf.gone_skipped == 4 and buf.skipped == 0 and buf.late == 0


def test_announcements_stay_bounded():
    buf = ReorderBuffer(window=2, timeout_s=1.0)
    for seq in range(1000):
        buf.gone(seq + 10, 0.0)
    assert len(buf._gone) <= 128
