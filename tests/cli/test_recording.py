"""Recording to MCAP and replaying onto the bus: exact bytes, order, pacing, frame routing, bad files.

Every test runs a real zenoh router (``router_endpoint``) and writes real files in tmp_path.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from swarmtrack_cli import mcap_io
from swarmtrack_cli.record import Recorder, RecordingStats
from swarmtrack_cli.replay import replay
from swarmtrack_cli.topics import TOPICS, parse_topics, topic_key, topic_of_key
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.rig import StereoRig
from swarmtrack_shared.testing import client_session, rig_replies

RIG = "rig0"


class Collector:
    """Subscriber that keeps (key, payload, attachment) of every sample, in arrival order."""

    def __init__(self, session, key: str) -> None:
        self.items: list[tuple[str, bytes, bytes | None]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes(), attachment))

    def count(self) -> int:
        with self._lock:
            return len(self.items)

    def close(self) -> None:
        self._sub.undeclare()


def frame_message(seq: int) -> tuple[bytes, bytes]:
    rng = np.random.default_rng(seq)
    left, right = (rng.integers(0, 256, (12, 16, 3), dtype=np.uint8) for _ in range(2))
    return schemas.encode_frame({"rig_id": RIG, "seq": seq, "capture_time_s": 50.0 + seq * 0.04}, left, right)


def scripted_messages(n_frames: int = 4) -> list[tuple[str, bytes, bytes | None]]:
    """Frames, detections, points, tracks and truth interleaved as the pipeline would send them,
    plus one sample without attachment (the recorder keeps whatever arrives)."""
    out = []
    for seq in range(n_frames):
        t = 50.0 + seq * 0.04
        out.append((keys.frames(RIG, "det-a"), *frame_message(seq)))
        out.append((keys.truth(RIG), *schemas.encode(schemas.TruthMsg(rig_id=RIG, seq=seq, capture_time_s=t, drones=[]))))
        det = schemas.Detection(box=(1.0, 2.0, 5.0, 6.0), score=0.9)
        out.append((keys.detections(RIG), *schemas.encode(schemas.DetectionsMsg(
            rig_id=RIG, seq=seq, capture_time_s=t, producer="det-a", width=16, height=12, left=[det], right=[det]))))
        out.append((keys.points(RIG), *schemas.encode(schemas.PointsMsg(rig_id=RIG, seq=seq, capture_time_s=t, points=[]))))
        out.append((keys.tracks(RIG), *schemas.encode(schemas.TracksMsg(rig_id=RIG, seq=seq, capture_time_s=t, tracks=[]))))
    out.append((keys.tracks(RIG), b"not json at all", None))
    return out


def publish_all(session, messages, gap_s: float = 0.005) -> None:
    publishers = {}
    for key, payload, attachment in messages:
        if key not in publishers:
            publishers[key] = session.declare_publisher(key)
        if attachment is None:
            publishers[key].put(payload)
        else:
            publishers[key].put(payload, attachment=attachment)
        time.sleep(gap_s)
    for publisher in publishers.values():
        publisher.undeclare()


def record(endpoint: str, path, messages, topics=TOPICS, gap_s: float = 0.005,
           serve_rig: StereoRig | None = None, **options) -> RecordingStats:
    """Record ``messages`` as published; raw frames kept unless ``frames=False`` is passed."""
    with client_session(endpoint) as producer, client_session(endpoint) as rec_session:
        queryable = None
        if serve_rig is not None:
            rig_json = serve_rig.model_dump_json()
            queryable = producer.declare_queryable(keys.rig(RIG), lambda q: q.reply(keys.rig(RIG), rig_json))
        recorder = Recorder(rec_session, path, topics, rig=RIG, **{"frames": True, **options}).start()
        time.sleep(0.3)  # subscriptions reach the router
        publish_all(producer, messages, gap_s)
        expected = sum(1 for key, *_ in messages if topic_of_key(key) in recorder.recorded_topics)
        wait_for(lambda: sum(n for name, n in recorder.counters.snapshot().items() if name.startswith("messages."))
                 >= expected, 5.0)
        stats = recorder.stop()
        if queryable is not None:
            queryable.undeclare()
    return stats


def test_pack_keeps_none_and_empty_attachments_apart():
    """The on-file framing round-trips payload and attachment, and None differs from b''."""
    for payload, attachment in [(b"abc", b'{"t":1}'), (b"", b""), (b"xyz", None), (b"\x00" * 9, b"\xff" * 3)]:
        assert mcap_io.unpack(mcap_io.pack(payload, attachment)) == (payload, attachment)
    with pytest.raises(mcap_io.RecordingError, match="runs past"):
        mcap_io.unpack(b"\x10\x00\x00\x00abc")


def test_topics_and_keys():
    """Topic names are validated; concrete keys map back to their topic; '*' records every rig."""
    assert parse_topics("tracks, points,tracks") == ("tracks", "points")
    with pytest.raises(ValueError, match="unknown or no topics"):
        parse_topics("tracks,bogus")
    assert topic_of_key(keys.frames("r1", "w9")) == "frames"
    assert topic_of_key(keys.truth("r1")) == "truth"
    assert topic_key("points", "*") == keys.any_rig(keys.points)
    with pytest.raises(ValueError):
        topic_of_key(keys.rig("r1"))


def test_replay_reproduces_bytes_and_order(router_endpoint, tmp_path):
    """Every recorded sample (payload, attachment, key) comes back byte-identical and in order;
    the file keeps capture times, receive times in order and per-key sequence numbers."""
    path = tmp_path / "run.mcap"
    messages = scripted_messages()
    stats = record(router_endpoint, path, messages)
    assert stats.dropped == 0
    assert stats.messages == {"frames": 4, "detections": 4, "points": 4, "tracks": 5, "truth": 4}

    reader = mcap_io.RecordingReader(path)
    stored = list(reader.messages())
    assert [(m.key, m.payload, m.attachment) for m in stored] == messages
    receive = [m.receive_time_ns for m in stored]
    assert receive == sorted(receive)
    assert stored[0].kind == "frame" and stored[0].capture_time_ns == 50_000_000_000
    assert stored[-1].capture_time_ns == stored[-1].receive_time_ns  # no attachment: receive time
    assert [m.sequence for m in stored if m.topic == "points"] == [0, 1, 2, 3]
    assert {c.key: c.messages for c in reader.channels}[keys.tracks(RIG)] == 5

    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        collector = Collector(listener, f"{keys.ROOT}/{keys.VERSION}/data/**")
        time.sleep(0.3)
        replay_stats = replay(player, reader, rate=0)
        wait_for(lambda: collector.count() >= len(messages), 5.0)
        collector.close()
    assert replay_stats.published == stats.messages
    assert collector.items == messages


def test_restamp_gives_each_frame_the_time_it_is_published(router_endpoint, tmp_path):
    """``restamp``: every frame comes back with its recorded payload and header but a capture time
    from the replay's wall clock (increasing, within the replay's span), as a live camera stamps
    it; a frame whose header is not a FrameHeader is published as recorded and counted; other
    topics cannot be restamped."""
    path = tmp_path / "frames.mcap"
    frames = [(keys.frames(RIG, "det-a"), *frame_message(seq)) for seq in range(5)]
    frames.append((keys.frames(RIG, "det-a"), b"\x00" * 8, b'{"not": "a frame header"}'))
    record(router_endpoint, path, frames, topics=("frames",), gap_s=0.04)
    reader = mcap_io.RecordingReader(path)
    with pytest.raises(ValueError, match="frames only"):
        replay(None, reader, restamp=True)  # refused before the bus is touched
    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        collector = Collector(listener, keys.frames(RIG, "det-a"))
        time.sleep(0.3)
        before = time.time()
        stats = replay(player, reader, rate=1.0, topics=("frames",), restamp=True)
        after = time.time()
        wait_for(lambda: collector.count() >= len(frames), 5.0)
        collector.close()
    assert stats.published == {"frames": 6} and stats.frames_not_restamped == 1
    received = [schemas.FrameHeader.model_validate_json(attachment) for _, _, attachment in collector.items[:5]]
    recorded = [schemas.FrameHeader.model_validate_json(attachment) for _, _, attachment in frames[:5]]
    times = [header.capture_time_s for header in received]
    assert before <= times[0] and times[-1] <= after and times == sorted(times)
    assert times[-1] - times[0] > 0.1  # paced: the recorded 40 ms apart, not all at once
    for got, sent in zip(received, recorded):
        assert got.model_copy(update={"capture_time_s": sent.capture_time_s}) == sent
    assert [payload for _, payload, _ in collector.items] == [payload for _, payload, _ in frames]
    assert collector.items[5][2] == frames[5][2]  # the bad header as recorded


def image_times(path) -> list[int]:
    """Log times of a recording's left-camera JPEG views."""
    with open(path, "rb") as handle:
        return [m.log_time for _, _, m in make_reader(handle).iter_messages(topics=[f"/swarmtrack/{RIG}/left/image"])]


def test_raw_frames_only_with_frames_else_images_at_the_image_rate(router_endpoint, tmp_path):
    """Raw frames are about 51 MB/s for the simulated rig (``record --duration 30``: 1.5 GB), so
    by default a recording holds no frame channel, only JPEG images of the frames at most
    ``image_rate_hz`` per rig, and replays what it holds; ``frames=True`` (``--frames``) keeps every
    frame raw, and pictures the same ones."""
    rig = StereoRig(rig_id=RIG, width=16, height=12, cx=8, cy=6)
    messages = [m for m in scripted_messages(10) if topic_of_key(m[0]) in ("frames", "tracks")]  # 25 frames/s
    plain, raw = tmp_path / "plain.mcap", tmp_path / "raw.mcap"
    stats = record(router_endpoint, plain, messages, gap_s=0.02, serve_rig=rig, frames=False, image_rate_hz=10)
    assert "frames" not in stats.messages and stats.messages["tracks"] == 11
    reader = mcap_io.RecordingReader(plain)
    assert "frames" not in {c.topic for c in reader.channels}
    shown = image_times(plain)
    assert 2 <= len(shown) < 10 and stats.images == len(shown)
    assert all(b - a >= 100_000_000 for a, b in zip(shown, shown[1:]))  # 10 Hz at most
    assert StereoRig.model_validate_json(reader.rigs[RIG]) == rig  # the views' calibration had it
    with client_session(router_endpoint) as player:
        replayed = replay(player, reader, rate=0).published
    assert replayed.get("frames", 0) == 0 and replayed["tracks"] == 11

    stats = record(router_endpoint, raw, messages, gap_s=0.02, serve_rig=rig, frames=True, image_rate_hz=10)
    assert stats.messages["frames"] == 10
    frames = [m.receive_time_ns for m in mcap_io.RecordingReader(raw).messages() if m.topic == "frames"]
    expected, last = [], None
    for t in frames:  # the first frame, then each one at least 100 ms after the last pictured
        if last is None or t - last >= 100_000_000:
            expected.append(t)
            last = t
    assert image_times(raw) == expected


def test_record_command_keeps_frames_only_when_asked():
    from swarmtrack_cli.recording import build_parser

    parse = build_parser().parse_args
    default = parse(["record", "--out", "x.mcap"])
    assert (default.frames, default.image_rate, "frames" in default.topics) == (False, 10.0, True)
    assert parse(["record", "--out", "x.mcap", "--frames", "--image-rate", "0"]).frames is True


def test_topic_selection_on_record_and_replay(router_endpoint, tmp_path):
    """Only the chosen topics are recorded, and replay can narrow them further."""
    path = tmp_path / "some.mcap"
    messages = scripted_messages(2)
    record(router_endpoint, path, messages, topics=("tracks", "truth"))
    reader = mcap_io.RecordingReader(path)
    assert {c.topic for c in reader.channels} == {"tracks", "truth"}
    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        collector = Collector(listener, f"{keys.ROOT}/{keys.VERSION}/data/**")
        time.sleep(0.3)
        replay(player, reader, rate=0, topics="truth")
        wait_for(lambda: collector.count() >= 2, 5.0)
        time.sleep(0.2)
        collector.close()
    assert collector.items == [m for m in messages if m[0] == keys.truth(RIG)]


def test_frames_are_rerouted_to_a_named_or_a_live_worker(router_endpoint, tmp_path):
    """Frames recorded for worker det-a go to --frames-to's worker, or round-robin to the live
    detectors (liveliness tokens); their bytes are unchanged and the recorded rig is served."""
    path = tmp_path / "frames.mcap"
    messages = [m for m in scripted_messages(4) if topic_of_key(m[0]) == "frames"]
    rig = StereoRig(rig_id=RIG, width=16, height=12, cx=8, cy=6)
    record(router_endpoint, path, messages, topics=("frames",), serve_rig=rig, gap_s=0.15)
    reader = mcap_io.RecordingReader(path)
    assert StereoRig.model_validate_json(reader.rigs[RIG]) == rig

    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        old = Collector(listener, keys.frames(RIG, "det-a"))
        new = Collector(listener, keys.frames(RIG, "det-new"))
        time.sleep(0.3)
        replay(player, reader, rate=0, frames_to="det-new")
        wait_for(lambda: new.count() >= 4, 5.0)
        assert [(p, a) for _, p, a in new.items] == [(p, a) for _, p, a in messages]
        assert old.count() == 0

        tokens = [listener.liveliness().declare_token(keys.detector_alive(RIG, w)) for w in ("det-x", "det-y")]
        live = {w: Collector(listener, keys.frames(RIG, w)) for w in ("det-x", "det-y")}
        player_thread = threading.Thread(target=lambda: replay(
            player, reader, rate=0.5, frames_to_live=True, wait_for_detectors_s=5.0))
        player_thread.start()
        served = rig_replies(listener, RIG)
        player_thread.join(30)
        wait_for(lambda: sum(c.count() for c in live.values()) >= 4, 5.0)
        for token in tokens:
            token.undeclare()
        for c in (old, new, *live.values()):
            c.close()
    assert served == [rig]
    assert [c.count() for c in live.values()] == [2, 2]
    got = sorted(p for c in live.values() for _, p, _ in c.items)
    assert got == sorted(p for _, p, _ in messages)


def test_live_workers_without_a_seen_subscriber_get_no_frames(router_endpoint, tmp_path):
    """A token alone does not make a worker routable (token and subscription travel separately;
    a frame put in between would vanish): with det-ghost's token but no subscriber, every frame
    goes to det-x, none is lost."""
    path = tmp_path / "frames.mcap"
    messages = [m for m in scripted_messages(4) if topic_of_key(m[0]) == "frames"]
    record(router_endpoint, path, messages, topics=("frames",), gap_s=0.05)
    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        tokens = [listener.liveliness().declare_token(keys.detector_alive(RIG, w)) for w in ("det-ghost", "det-x")]
        collector = Collector(listener, keys.frames(RIG, "det-x"))
        stats = replay(player, mcap_io.RecordingReader(path), rate=0, frames_to_live=True,
                                 wait_for_detectors_s=5.0)
        wait_for(lambda: collector.count() >= 4, 5.0)
        for token in tokens:
            token.undeclare()
        collector.close()
    assert stats.frames_dropped_no_worker == 0 and stats.published["frames"] == 4
    assert collector.count() == 4


def test_live_frames_go_to_the_worker_with_the_fewest_unanswered(router_endpoint, tmp_path):
    """A live worker's frame stays in flight until its detections come back, as the camera
    counts them: det-x answers every frame, det-y none, so after one frame each every frame goes
    to det-x (taken in turn, they would split evenly)."""
    path = tmp_path / "frames.mcap"
    messages = [(keys.frames(RIG, "det-a"), *frame_message(seq)) for seq in range(8)]
    record(router_endpoint, path, messages, topics=("frames",), gap_s=0.02)
    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        answers = listener.declare_publisher(keys.detections(RIG))

        def answer(sample) -> None:  # det-x: detections of each frame at once
            header = schemas.FrameHeader.model_validate_json(sample.attachment.to_bytes())
            payload, attachment = schemas.encode(schemas.DetectionsMsg(
                rig_id=RIG, seq=header.seq, capture_time_s=header.capture_time_s, producer="det-x", width=16,
                height=12, left=[], right=[]))
            answers.put(payload, attachment=attachment)

        answering = listener.declare_subscriber(keys.frames(RIG, "det-x"), answer)
        tokens = [listener.liveliness().declare_token(keys.detector_alive(RIG, w)) for w in ("det-x", "det-y")]
        live = {w: Collector(listener, keys.frames(RIG, w)) for w in ("det-x", "det-y")}
        time.sleep(0.3)
        stats = replay(player, mcap_io.RecordingReader(path), rate=1.0, frames_to_live=True, wait_for_detectors_s=5.0)
        wait_for(lambda: sum(c.count() for c in live.values()) >= 8, 5.0)
        for entity in (*tokens, answering, answers):
            entity.undeclare()
        for c in live.values():
            c.close()
    assert stats.published["frames"] == 8
    assert {w: c.count() for w, c in live.items()} == {"det-x": 7, "det-y": 1}


def test_max_in_flight_drops_and_announces_frames_no_worker_can_take(router_endpoint, tmp_path):
    """``max_in_flight``: as the live camera, a frame that finds every live worker holding that many
    unanswered is not sent but announced dropped (``no_detector``), so the tracker does not wait:
    det-y never answers, so with a cap of 2 it gets two frames and the other six are dropped."""
    path = tmp_path / "frames.mcap"
    messages = [(keys.frames(RIG, "det-a"), *frame_message(seq)) for seq in range(8)]
    record(router_endpoint, path, messages, topics=("frames",), gap_s=0.02)
    reader = mcap_io.RecordingReader(path)
    with pytest.raises(ValueError, match="frames_to_live"):
        replay(None, reader, max_in_flight=2)
    with client_session(router_endpoint) as listener, client_session(router_endpoint) as player:
        token = listener.liveliness().declare_token(keys.detector_alive(RIG, "det-y"))
        frames, dropped = Collector(listener, keys.frames(RIG, "det-y")), Collector(listener, keys.dropped(RIG))
        time.sleep(0.3)
        stats = replay(player, reader, rate=1.0, frames_to_live=True, max_in_flight=2, wait_for_detectors_s=5.0)
        wait_for(lambda: frames.count() + dropped.count() >= 8, 5.0)
        token.undeclare()
        frames.close()
        dropped.close()
    assert (stats.published["frames"], stats.frames_dropped_busy, stats.frames_dropped_no_worker) == (2, 6, 0)
    assert frames.count() == 2
    announced = [schemas.decode(schemas.FrameDroppedMsg, payload, attachment) for _, payload, attachment in dropped.items]
    assert [(m.seq, m.reason) for m in announced] == [(seq, "no_detector") for seq in range(2, 8)]


def test_rate_paces_the_replay(router_endpoint, tmp_path):
    """Rate 1 takes about the recorded span, rate 4 about a quarter of it, rate 0 no pacing at all."""
    path = tmp_path / "paced.mcap"
    messages = [(keys.tracks(RIG), *schemas.encode(schemas.TracksMsg(rig_id=RIG, seq=i, capture_time_s=float(i), tracks=[])))
                for i in range(6)]
    record(router_endpoint, path, messages, topics=("tracks",), gap_s=0.1)
    reader = mcap_io.RecordingReader(path)
    span_s = reader.duration_s
    assert 0.4 < span_s < 1.5
    with client_session(router_endpoint) as player:
        real = replay(player, reader, rate=1.0).duration_s
        fast = replay(player, reader, rate=4.0).duration_s
        unpaced = replay(player, reader, rate=0).duration_s
    assert span_s * 0.9 < real < span_s + 1.0
    assert span_s / 4 * 0.9 < fast < real
    assert unpaced < fast


def test_bad_files_are_refused_clearly(tmp_path):
    """Missing, non-MCAP, truncated and corrupted files raise RecordingError saying which; the CLI
    exits 2 with the message."""
    good = tmp_path / "good.mcap"
    with open(good, "wb") as handle:
        writer = Writer(handle)
        writer.start(profile=mcap_io.PROFILE, library="test")
        schema = writer.register_schema("tracks", "jsonschema", b"{}")
        channel = writer.register_channel(keys.tracks(RIG), mcap_io.MESSAGE_ENCODING, schema, {"topic": "tracks"})
        rng = np.random.default_rng(0)
        for i in range(200):  # incompressible, so the middle of the file lies inside a chunk
            payload = rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
            writer.add_message(channel, log_time=i, data=mcap_io.pack(payload, b"{}"), publish_time=i)
        writer.finish()
    data = good.read_bytes()
    assert len(list(mcap_io.RecordingReader(good).messages())) == 200

    with pytest.raises(mcap_io.RecordingError, match="not found"):
        mcap_io.RecordingReader(tmp_path / "missing.mcap")
    (tmp_path / "text.mcap").write_text("hello, I am not a recording")
    with pytest.raises(mcap_io.RecordingError, match="not an MCAP file"):
        mcap_io.RecordingReader(tmp_path / "text.mcap")
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(mcap_io.RecordingError, match="truncated"):
        mcap_io.RecordingReader(tmp_path / "cut.mcap")
    flipped = bytearray(data)
    middle = len(data) // 2
    flipped[middle:middle + 64] = bytes(b ^ 0x5A for b in flipped[middle:middle + 64])
    (tmp_path / "flipped.mcap").write_bytes(bytes(flipped))
    with pytest.raises(mcap_io.RecordingError, match="corrupt"):
        list(mcap_io.RecordingReader(tmp_path / "flipped.mcap").messages())

    # Uncompressed, a flipped byte inside a message decodes fine: only the chunk's CRC finds it,
    # and before any message of that chunk comes out.
    plain = tmp_path / "plain.mcap"
    with open(plain, "wb") as handle:
        writer = Writer(handle, compression=CompressionType.NONE, chunk_size=20_000)
        writer.start(profile=mcap_io.PROFILE, library="test")
        schema = writer.register_schema("tracks", "jsonschema", b"{}")
        channel = writer.register_channel(keys.tracks(RIG), mcap_io.MESSAGE_ENCODING, schema, {"topic": "tracks"})
        for i in range(200):
            writer.add_message(channel, log_time=i, data=mcap_io.pack(bytes([i % 251]) * 500, b"{}"), publish_time=i)
        writer.finish()
    data = bytearray(plain.read_bytes())
    where = data.index(bytes([150]) * 500) + 250  # the middle of message 150's payload
    data[where] ^= 0xFF
    (tmp_path / "plain_flipped.mcap").write_bytes(bytes(data))
    seen = []
    with pytest.raises(mcap_io.RecordingError, match="corrupt"):
        for message in mcap_io.RecordingReader(tmp_path / "plain_flipped.mcap").messages():
            seen.append(message.payload)
    assert 0 < len(seen) < 150 and all(len(set(p)) == 1 for p in seen)

    result = subprocess.run([sys.executable, "-m", "swarmtrack_cli.recording", "replay", str(tmp_path / "cut.mcap")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "truncated" in result.stderr


def test_cli_record_info_replay(router_endpoint, tmp_path):
    """``record --duration`` in its own process writes what was published meanwhile; ``info``
    lists it; ``replay --rate 0`` publishes it again."""
    path = tmp_path / "cli.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    recorder = subprocess.Popen(
        [sys.executable, "-m", "swarmtrack_cli.recording", "record", "--out", str(path), "--topics", "tracks",
         "--rig", RIG, "--duration", "4", "--router", router_endpoint],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with client_session(router_endpoint) as producer:
            publisher = producer.declare_publisher(keys.tracks(RIG))
            seq = 0
            while recorder.poll() is None and seq < 400:
                payload, attachment = schemas.encode(schemas.TracksMsg(rig_id=RIG, seq=seq, capture_time_s=float(seq), tracks=[]))
                publisher.put(payload, attachment=attachment)
                seq += 1
                time.sleep(0.02)
            publisher.undeclare()
        output, _ = recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    assert recorder.returncode == 0, output
    stored = list(mcap_io.RecordingReader(path).messages())
    assert len(stored) > 10, output
    seqs = [schemas.decode(schemas.TracksMsg, m.payload, m.attachment).seq for m in stored]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost in between

    info = subprocess.run([sys.executable, "-m", "swarmtrack_cli.recording", "info", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and keys.tracks(RIG) in info.stdout and f"{len(stored)}" in info.stdout

    with client_session(router_endpoint) as listener:
        collector = Collector(listener, keys.tracks(RIG))
        time.sleep(0.3)
        replayed = subprocess.run([sys.executable, "-m", "swarmtrack_cli.recording", "replay", str(path),
                                   "--rate", "0", "--router", router_endpoint],
                                  capture_output=True, text=True, timeout=60)
        wait_for(lambda: collector.count() >= len(stored), 5.0)
        collector.close()
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
    assert [(p, a) for _, p, a in collector.items] == [(m.payload, m.attachment) for m in stored]


def test_unwritable_output_is_refused(router_endpoint, tmp_path):
    """A recording into a folder that does not exist fails at start, naming the path."""
    with client_session(router_endpoint) as session:
        recorder = Recorder(session, tmp_path / "absent" / "run.mcap", ["tracks"])
        with pytest.raises(mcap_io.RecordingError, match="cannot write recording"):
            recorder.start()
