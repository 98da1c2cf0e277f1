"""PeriodicStats' log lines: what was counted in each interval, then the running totals."""

import logging
import time

from swarmtrack_shared.bus import Counters
from swarmtrack_shared.service import PeriodicStats, interval_counts


def test_interval_counts_are_differences_and_leave_out_quiet_counters():
    assert interval_counts({"a": 10, "b": 4, "c": 2}, {"a": 7, "b": 4}) == {"a": 3, "c": 2}
    assert interval_counts({"a": 1}, {"a": 1}) == {}


def test_each_stats_line_says_what_its_interval_counted(caplog):
    """Guards issue 31's finding: "stats over 10s" printed running totals. A counter that went
    1 -> 5 over the second interval reads 4 there; the totals follow."""
    logger = logging.getLogger("swarmtrack.test.stats")
    counters = Counters()
    counters.inc("before")  # counted before the stats started: in the totals, not the first interval
    stats = PeriodicStats(logger, counters, interval_s=0.3).start()
    counters.inc("frames")
    with caplog.at_level(logging.INFO, logger=logger.name):
        deadline = time.monotonic() + 5.0
        while not any("stats over" in r.getMessage() for r in caplog.records) and time.monotonic() < deadline:
            time.sleep(0.02)
        for _ in range(4):
            counters.inc("frames")
        seen = sum("stats over" in r.getMessage() for r in caplog.records)
        while sum("stats over" in r.getMessage() for r in caplog.records) == seen and time.monotonic() < deadline:
            time.sleep(0.02)
        stats.stop()
    lines = [r.getMessage() for r in caplog.records if "stats over" in r.getMessage()]
    assert "{'frames': 1}; totals: {'before': 1, 'frames': 1}" in lines[0]
    assert "{'frames': 4}; totals: {'before': 1, 'frames': 5}" in lines[1]
