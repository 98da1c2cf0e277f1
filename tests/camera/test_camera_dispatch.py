"""The camera's routing of frames to live detectors (pure logic)."""

from swarmtrack_camera.dispatch import Dispatcher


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
