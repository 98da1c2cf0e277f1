"""Run inside one host's network namespace: log what that host's router delivers, one JSON line each.

    python observe.py OUT.jsonl [detections] [dropped] [tracks] [points] [alive] [KIND:RIG ...]

Lines: ``{"kind", "rig", "t" (wall time received), "seq", "producer"}`` (``tracks`` also ``"n"``,
the number of tracks: a TracksMsg without any adds no history row, and ``"confirmed"``, their ids);
for ``alive`` (detector liveliness tokens) ``{"kind": "alive", "t", "worker", "put"}``. A kind
observes rig0's messages, ``KIND:RIG`` another rig's (``tracks:world``). Stops on SIGTERM.
"""

import json
import sys
import threading

import zenoh

from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import BusSettings, open_session
from swarmtrack_shared.service import stop_on_signals

MESSAGES = {"detections": (keys.detections, schemas.DetectionsMsg), "dropped": (keys.dropped, schemas.FrameDroppedMsg),
            "tracks": (keys.tracks, schemas.TracksMsg), "points": (keys.points, schemas.PointsMsg)}


def main(out_path: str, kinds: list[str]) -> None:
    import time

    stop = stop_on_signals()
    lock = threading.Lock()
    out = open(out_path, "a", buffering=1)

    def write(record: dict) -> None:
        with lock:
            out.write(json.dumps(record) + "\n")

    settings = BusSettings(connect=["tcp/127.0.0.1:7447"], connect_timeout_ms=-1, lease_ms=1000, keep_alive=4,
                           retry={})
    with open_session(settings) as session:
        subscribers = []
        for kind in kinds:
            if kind == "alive":
                def on_token(sample):
                    write({"kind": "alive", "t": time.time(), "put": sample.kind == zenoh.SampleKind.PUT,
                           "worker": keys.worker_of_detector_key(str(sample.key_expr))})
                subscribers.append(session.liveliness().declare_subscriber(keys.detectors_alive("rig0"), on_token,
                                                                           history=True))
                continue
            kind, _, rig = kind.partition(":")
            key, cls = MESSAGES[kind]

            def on_sample(sample, kind=kind, cls=cls):
                attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
                msg = schemas.decode(cls, sample.payload.to_bytes(), attachment)
                record = {"kind": kind, "rig": msg.rig_id, "t": time.time(), "seq": msg.seq, "producer": msg.producer}
                if kind == "tracks":
                    record["n"] = len(msg.tracks)
                    record["confirmed"] = [t.id for t in msg.tracks if t.status == "confirmed"]
                write(record)
            subscribers.append(session.declare_subscriber(key(rig or "rig0"), on_sample))
        write({"kind": "ready", "t": time.time()})
        stop.wait()
        for sub in subscribers:
            sub.undeclare()
    out.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
