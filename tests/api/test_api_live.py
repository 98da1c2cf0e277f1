"""The live state of each rig on its own (no bus): current tracks, recent frames, previews."""

from __future__ import annotations

import pytest
from swarmtrack_shared import schemas

from swarmtrack_api.live import LiveState


def _header(rig: str, seq: int) -> schemas.PreviewHeader:
    return schemas.PreviewHeader(rig_id=rig, seq=seq, capture_time_s=seq * 0.04, width=64, height=64, scale=0.5,
                                 detections=[])


def test_ring_keeps_the_last_frames_and_previews(make_track, make_tracks_msg):
    """Tracks are found by seq while among the last ``tracks_frames``; previews by seq while among
    the last ``previews_kept``; a repeated seq replaces its frame."""
    live = LiveState(stale_after_s=None, previews_kept=2, tracks_frames=3)
    for seq in range(5):
        live.add_tracks(make_tracks_msg("rig0", seq, seq * 0.04, [make_track(1)]))
        live.add_preview(_header("rig0", seq), b"\xff\xd8" + bytes([seq]))
    live.add_tracks(make_tracks_msg("rig0", 3, 9.0, [make_track(7)]))
    assert [live.tracks_at("rig0", s) is not None for s in range(5)] == [False, False, True, True, True]
    assert live.tracks_at("rig0", 3).tracks[0].id == 7 and live.tracks_at("rig1", 3) is None
    assert live.preview("rig0").header.seq == 4 and live.preview("rig0", 3).jpeg == b"\xff\xd8\x03"
    assert live.preview("rig0", 2) is None and live.preview("rig1") is None
    activity = live.activity()["rig0"]
    assert (activity.tracks_messages, activity.last_tracks_seq, activity.previews, activity.last_preview_seq) == (6, 3, 5, 4)
    with pytest.raises(ValueError, match="previews_kept"):
        LiveState(stale_after_s=None, previews_kept=0, tracks_frames=1)


def test_current_tracks_go_stale_on_the_receive_clock(make_track, make_tracks_msg):
    """A rig drops out of the current tracks stale_after_s after its last message arrived; a rig
    that sent only previews has no current tracks."""
    now = [100.0]
    live = LiveState(stale_after_s=1.0, previews_kept=1, tracks_frames=1, clock=lambda: now[0])
    live.add_tracks(make_tracks_msg("rig0", 1, 5.0, [make_track(1)]))
    now[0] = 100.5
    live.add_tracks(make_tracks_msg("rig1", 1, 5.0, [make_track(1)]))
    live.add_preview(_header("rig2", 1), b"\xff\xd8")
    now[0] = 101.2
    assert list(live.current()) == ["rig1"]
    assert list(live.current(include_stale=True)) == ["rig0", "rig1"]
    assert [msg.rig_id for msg, _ in live.find(1)] == ["rig1"]
    assert list(live.activity()) == ["rig0", "rig1", "rig2"]


def test_replayed_history_does_not_replace_the_current_frame(make_track, make_tracks_msg):
    """An older message (capture time) arriving within 2 s of the current one is replayed history:
    it is kept among the recent frames but the current tracks stay; once the current one is 2 s old,
    an older clock is a restarted camera and wins."""
    now = [10.0]
    live = LiveState(stale_after_s=None, previews_kept=1, tracks_frames=8, clock=lambda: now[0])
    live.add_tracks(make_tracks_msg("rig0", 50, 2.0, [make_track(1)]))
    now[0] = 11.0
    live.add_tracks(make_tracks_msg("rig0", 20, 0.8, [make_track(2)]))  # from the tracker's cache
    assert live.current()["rig0"].message.seq == 50
    assert live.tracks_at("rig0", 20) is not None and live.activity()["rig0"].last_tracks_seq == 20
    now[0] = 12.5
    live.add_tracks(make_tracks_msg("rig0", 0, 0.0, [make_track(3)]))  # a camera restarted at t = 0
    assert live.current()["rig0"].message.seq == 0
