"""What moving a stereo pair over the bus costs, per hop, by frame size and encoding.

For each frame size (a simulator pair of hd_30's 1920x1080 and paper_30's 800x800) and encoding
(raw ``bgr8``, ``jpeg`` at two qualities): the camera's encode (``schemas.encode_frame``), the
transport (a put on the frames key to the delivery in a subscriber process of its own, through a
zenoh router on loopback, sessions as clients, as ``swarmtrack up`` runs them), and the detector's
decode (``schemas.decode_frame``, timed in the sending process on the same payloads, so a slow decode
does not queue the samples behind it), each p50 / p95 over ``--pairs`` pairs sent 40 ms apart
(25 fps), with the bytes a pair takes on the wire and the mean absolute pixel error a lossy
encoding leaves.

    .venv/bin/python benchmarks/bench_transport.py [--pairs 60] [--scenarios hd_30 paper_30] [--shm-pool-mb 16 256]

``--shm-pool-mb``: the publishing session's shared-memory pool (``BusSettings.shm_pool_bytes``), one row
set each (default: zenoh's own, 16 MiB; a pair larger than the pool goes through the TCP link).
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np

from swarmtrack_camera.sim import Simulator, load_scenario
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import declare_publisher, wait_for
from swarmtrack_shared.testing import client_session, local_router

import provenance  # benchmarks/provenance.py

ENCODINGS = (("bgr8", 90), ("jpeg", 90), ("jpeg", 75))
FRAME_PERIOD_S = 0.04


def subscriber(endpoint: str, key: str, results, ready, stop) -> None:
    """Child process: every sample's arrival wall time goes to ``results`` (the decode is timed
    apart: done here, a slow decode would queue the next samples and count as transport) until
    ``stop`` is set. It closes its session then: a process ended by a signal leaves zenoh's
    shared-memory files in /dev/shm."""
    import json

    def on_sample(sample) -> None:
        arrived = time.time()
        seq = json.loads(sample.attachment.to_bytes())["seq"]
        results.put((seq, arrived))

    with client_session(endpoint) as session:
        sub = session.declare_subscriber(key, on_sample)
        ready.set()
        stop.wait(timeout=600)
        sub.undeclare()


def measure(endpoint: str, pairs: list[tuple[np.ndarray, np.ndarray]], encoding: str, quality: int, count: int,
            shm_pool_bytes: int | None = None) -> dict:
    key = keys.frames("rig0", "bench")
    context = multiprocessing.get_context("spawn")
    results, ready, stop = context.Queue(), context.Event(), context.Event()
    child = context.Process(target=subscriber, args=(endpoint, key, results, ready, stop))
    child.start()
    encode_s, decode_s, sent_at, sizes, errors = [], [], {}, [], []
    try:
        assert ready.wait(60)
        with client_session(endpoint, shm_pool_bytes=shm_pool_bytes) as session:
            publisher = declare_publisher(session, key)
            assert wait_for(lambda: publisher.matching_status.matching, 10.0)
            for seq in range(count):
                left, right = pairs[seq % len(pairs)]
                started = time.perf_counter()
                payload, attachment = schemas.encode_frame(
                    {"rig_id": "rig0", "seq": seq, "capture_time_s": seq * FRAME_PERIOD_S, "producer": "bench"},
                    left, right, encoding, quality)
                encode_s.append(time.perf_counter() - started)
                sizes.append(len(payload))
                if seq < 2 * len(pairs):
                    started = time.perf_counter()
                    _, decoded, _ = schemas.decode_frame(payload, attachment)
                    decode_s.append(time.perf_counter() - started)
                    errors.append(float(np.abs(decoded.astype(np.int16) - left).mean()))
                sent_at[seq] = time.time()
                publisher.put(payload, attachment=attachment)
                time.sleep(max(0.0, FRAME_PERIOD_S - (time.perf_counter() - started)))
            got = [results.get(timeout=60) for _ in range(count)]
    finally:
        stop.set()
        child.join(10)
        if child.is_alive():  # it did not close in time
            child.terminate()
            child.join(10)
    transport = np.array([arrived - sent_at[seq] for seq, arrived in got]) * 1e3
    decode = np.array(decode_s) * 1e3
    encode = np.array(encode_s) * 1e3
    return {"encode": encode, "transport": transport, "decode": decode, "mb": np.mean(sizes) / 1e6,
            "error": float(np.mean(errors)) if errors else 0.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, default=60, help="pairs sent per row (after 5 not counted)")
    parser.add_argument("--scenarios", nargs="+", default=["hd_30", "paper_30"])
    parser.add_argument("--shm-pool-mb", type=int, nargs="+", default=[None], help="the publisher's shared-memory pool, MiB")
    parser.add_argument("--encodings", nargs="+", default=[f"{e} {q}" if e == "jpeg" else e for e, q in ENCODINGS],
                        help="of bgr8, 'jpeg 90', 'jpeg 75'")
    args = parser.parse_args()
    print(f"{provenance.cpu_model()}, load {provenance.load_1min()}, zenoh {provenance.versions().get('eclipse-zenoh')}"
          " | a Python router on loopback, publisher and subscriber in separate processes, 25 fps")
    print(f"{'frames':<18} {'shm pool':>8}  {'encoding':<9} {'MB/pair':>7} {'encode p50/p95':>15} {'transport p50/p95':>18} "
          f"{'decode p50/p95':>15} {'pixel err':>9}")
    with local_router() as endpoint:
        for name in args.scenarios:
            scenario = load_scenario(name)
            sim = Simulator(scenario, scenario.build_rig())
            frames = [sim.step() for _ in range(4)]
            pairs = [(f.left, f.right) for f in frames]
            size = f"{frames[0].left.shape[1]}x{frames[0].left.shape[0]}"
            for pool_mb, (encoding, quality) in [(mb, eq) for mb in args.shm_pool_mb for eq in ENCODINGS]:
                label = encoding if encoding == "bgr8" else f"jpeg {quality}"
                if label not in args.encodings:
                    continue
                r = measure(endpoint, pairs, encoding, quality, args.pairs + 5,
                            None if pool_mb is None else pool_mb << 20)

                def p(values):
                    values = values[2:]  # the first pairs warm the sessions and buffers
                    return f"{np.percentile(values, 50):6.1f}/{np.percentile(values, 95):6.1f}"

                pool = "16 MiB" if pool_mb is None else f"{pool_mb} MiB"
                print(f"{name + ' ' + size:<18} {pool:>8}  {label:<9} {r['mb']:7.2f} {p(r['encode']):>15} {p(r['transport']):>18} "
                      f"{p(r['decode']):>15} {r['error']:9.2f}", flush=True)


if __name__ == "__main__":
    main()
