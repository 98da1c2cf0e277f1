"""Several hosts for real: routers per host joined by explicit endpoints, links cut and restored.

Runs in network namespaces (see conftest.py); skipped with a message where they cannot be made.
"""

from __future__ import annotations

import json
import signal
import os
import time
from pathlib import Path

import pytest

from swarmtrack_shared.bus import wait_for

pytestmark = pytest.mark.integration


def save_measurements(name: str, figures: dict) -> None:
    """With SWARMTRACK_MEASURE_OUT set (benchmarks/measure_tests.py), a passing test's figures go to
    <dir>/<name>.json, which the hosts table of docs/deployment.md is written from."""
    if out := os.environ.get("SWARMTRACK_MEASURE_OUT"):
        (Path(out) / f"{name}.json").write_text(json.dumps(figures, indent=1))


def records(path: Path, kind: str | None = None) -> list[dict]:
    if not path.exists():
        return []
    lines = [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]
    return [r for r in lines if kind is None or r["kind"] == kind]


@pytest.fixture(scope="module")
def running(cluster):
    """The deployment once tracks reach the API host and both detector hosts get frames."""
    seen_at_camera = cluster.observe("camera", "detections", "dropped", "alive")
    seen_at_api = cluster.observe("api", "tracks")
    producers = lambda: {r["producer"] for r in records(seen_at_camera, "detections")}  # noqa: E731
    ok = wait_for(lambda: len(producers()) == 2 and len(records(seen_at_api, "tracks")) > 20, 90, 0.5)
    assert ok, ("deployment did not come up: " + f"producers {producers()}, "
                f"{len(records(seen_at_api, 'tracks'))} tracks messages at the API host\n"
                + "\n".join(f"--- {h}\n{cluster.log(h)[-1500:]}" for h in cluster.procs))
    return cluster, seen_at_camera, seen_at_api


def test_detector_hosts_share_frames_once_and_a_cut_host_is_routed_around(running):
    cluster, seen, _ = running
    t0 = time.time()
    time.sleep(3.0)
    steady = [r for r in records(seen, "detections") if r["t"] >= t0]
    by_producer = {p: sum(r["producer"] == p for r in steady) for p in {r["producer"] for r in steady}}
    assert len(by_producer) == 2 and min(by_producer.values()) > 3, by_producer
    seqs = [r["seq"] for r in records(seen, "detections")]
    assert len(seqs) == len(set(seqs)), "a frame was detected twice"

    cut = cluster.link("detector-a", up=False)
    assert wait_for(lambda: [r for r in records(seen, "alive") if not r["put"] and r["t"] > cut
                             and r["worker"] == "detector-a-detector"], 5.0, 0.05), "the cut host's token stayed"
    gone = next(r["t"] for r in records(seen, "alive") if not r["put"] and r["t"] > cut) - cut
    time.sleep(3.0)
    restored = cluster.link("detector-a", up=True)
    detections = records(seen, "detections")
    during = [r for r in detections if cut + 1.5 <= r["t"] <= restored]
    assert during and {r["producer"] for r in during} == {"detector-b-detector"}
    # Frames sent to the cut host are never answered: seqs with neither detections nor a drop notice.
    answered = {r["seq"] for r in detections} | {r["seq"] for r in records(seen, "dropped")}
    last_seq = max(r["seq"] for r in during)
    lost = [s for s in range(min(answered), last_seq) if s not in answered]
    first_after = {s: min((r["t"] for r in detections if r["seq"] > s), default=restored) for s in lost}
    lost_after_cut = [s for s in lost if first_after[s] >= cut]
    last_routed_to_cut = max((first_after[s] for s in lost_after_cut), default=cut) - cut
    print(f"\ncut: token gone at the camera host after {gone:.2f} s; last frame lost to the cut host "
          f"within {last_routed_to_cut:.2f} s; {len(lost_after_cut)} frames lost; "
          f"{len(during)} frames detected by the other host meanwhile")
    assert gone < 1.5
    assert last_routed_to_cut < 1.5, f"frames still went to the cut host {last_routed_to_cut:.2f} s after the cut"

    def rejoined():
        return [r for r in records(seen, "detections") if r["t"] > restored and r["producer"] == "detector-a-detector"]
    assert wait_for(rejoined, 15.0, 0.05), (
        f"the restored host got no frames again; tokens since the cut: "
        f"{[r for r in records(seen, 'alive') if r['t'] > cut]}, restored at {restored}\n--- camera\n"
        + cluster.log("camera")[-3000:] + "\n--- detector-a\n" + cluster.log("detector-a")[-3000:])
    back = rejoined()[0]["t"] - restored
    print(f"restored: detections from the rejoined host after {back:.2f} s")
    # Routing: no frame went to two hosts. A repeat of one host's message is the transport's, not
    # the routing's: it may come only while the healed link's routes settle (the tracker's reorder
    # buffer drops it and counts it: reorder.duplicates, or reorder.late once released).
    answers: dict[int, list[dict]] = {}
    for r in records(seen, "detections"):
        answers.setdefault(r["seq"], []).append(r)
    twice = {seq: rs for seq, rs in answers.items() if len(rs) > 1}
    assert all(len({r["producer"] for r in rs}) == 1 for rs in twice.values()), f"a frame went to two hosts: {twice}"
    assert all(r["t"] >= restored for rs in twice.values() for r in rs[1:]), f"a repeat before the link healed: {twice}"
    if twice:
        print(f"repeated after the link healed (the transport's): {twice}")
    save_measurements("hosts_link_cut", {"token_gone_s": gone, "last_frame_lost_s": last_routed_to_cut,
                                         "frames_lost": len(lost_after_cut), "frames_by_other_host": len(during),
                                         "rejoined_s": back})


def test_cpu_host_router_restart_services_reconnect_and_tracks_resume(running):
    cluster, _, seen_at_api = running
    router_pid = cluster.children("cpu")["router"]
    os.kill(router_pid, signal.SIGKILL)
    killed = time.time()

    def router_back() -> bool:
        pid = cluster.children("cpu").get("router")
        probe = cluster.exec("cpu", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/7447", check=False)
        return pid != router_pid and probe.returncode == 0
    assert wait_for(router_back, 15.0, 0.05), "the CPU host's router did not come back:\n" + cluster.log("cpu")[-2000:]
    back = time.time()
    assert wait_for(lambda: [r for r in records(seen_at_api, "tracks") if r["t"] > back], 10.0, 0.05), \
        "no tracks after the router restart:\n" + cluster.log("cpu")[-3000:]
    resumed = next(r["t"] for r in records(seen_at_api, "tracks") if r["t"] > back)
    gaps = [r["t"] for r in records(seen_at_api, "tracks") if r["t"] > killed - 1]
    print(f"\nCPU router: back {back - killed:.2f} s after kill -9 (0.5 s backoff + start); tracks at the API "
          f"host {resumed - back:.2f} s after it listens ({resumed - killed:.2f} s after the kill); "
          f"{len(gaps)} tracks messages since")
    assert resumed - back < 3.0
    # The services were not restarted: they reconnected by themselves.
    assert "restarted tracker" not in cluster.log("cpu") and "restarted triangulator" not in cluster.log("cpu")
    status = cluster.exec("api", sys_python(), "-c", "import json, urllib.request; print(json.load(urllib.request."
                          "urlopen('http://127.0.0.1:8000/api/v1/tracks', timeout=5))['count'])")
    assert int(status.stdout) > 0
    save_measurements("hosts_router_restart", {"router_back_s": back - killed, "tracks_after_listening_s":
                                               resumed - back, "tracks_after_kill_s": resumed - killed})


def sys_python() -> str:
    import sys

    return sys.executable


def test_api_host_partitioned_for_ten_seconds_keeps_a_history_without_gap(running):
    """Case (b): the API host cut off for 10 s while the camera runs at 25 fps. Once the link is
    back, every TracksMsg the tracker published meanwhile (seen on the CPU host itself) is in the
    API's history (the tracker's AdvancedPublisher cache, recovered by the API's
    AdvancedSubscriber), and none twice."""
    import sqlite3
    from contextlib import closing

    cluster, _, seen_at_api = running
    cluster.restart_host("camera", ["camera.speed=1.0"])  # 25 fps from here on; the other cases run slower
    restarted = time.time()
    published = cluster.observe("cpu", "tracks")
    assert wait_for(lambda: len([r for r in records(seen_at_api, "tracks") if r["t"] > restarted + 3]) > 25, 60, 0.5), \
        "no tracks at the API host after the camera host's restart:\n" + cluster.log("camera")[-2000:]
    db = cluster.tmp / "api" / "swarmtrack-history.sqlite3"

    def stored(first: int, last: int) -> set[int]:
        with closing(sqlite3.connect(db, timeout=5)) as conn:
            return {s for (s,) in conn.execute("SELECT DISTINCT seq FROM track_states WHERE seq BETWEEN ? AND ?",
                                               (first, last))}

    cut = cluster.link("api", up=False)
    time.sleep(10.0)
    healed = cluster.link("api", up=True)
    time.sleep(0.1)  # the observer's last lines

    def window(last: float) -> list[int]:  # seqs of the messages with tracks from 1 s before the cut to `last`
        return sorted({r["seq"] for r in records(published, "tracks") if cut - 1 <= r["t"] <= last and r["n"]})

    def missing(seqs: list[int]) -> list[int]:
        have = stored(seqs[0], seqs[-1])
        return [s for s in seqs if s not in have]
    during = [r for r in records(published, "tracks") if cut <= r["t"] <= healed]
    reached_api = [r for r in records(seen_at_api, "tracks") if cut + 0.5 <= r["t"] <= healed]
    assert len(during) > 50 and not reached_api, (len(during), len(reached_api))  # traffic went on; the cut held
    outage = window(healed)
    complete = wait_for(lambda: not missing(outage), 30.0, 0.1)
    recovered = time.time() - healed
    time.sleep(2.0)
    outage_and_after = window(time.time() - 1.0)  # and no gap where the live samples took over
    complete = complete and wait_for(lambda: not missing(outage_and_after), 10.0, 0.2)
    with closing(sqlite3.connect(db, timeout=5)) as conn:
        duplicates = conn.execute("SELECT count(*) FROM (SELECT 1 FROM track_states GROUP BY rig_id, track_id, seq "
                                  "HAVING count(*) > 1)").fetchone()[0]
    lost = missing(outage_and_after)
    # bus.HistorySubscriber's repair, when the CPU host's router lost the API's subscription.
    resubscribed = cluster.log("api").count("subscribing anew")
    print(f"\nAPI host partitioned 10 s: the tracker published {len(during)} TracksMsg meanwhile "
          f"({len(during) / (healed - cut):.1f}/s); {len(outage) - len(missing(outage))} of {len(outage)} with "
          f"tracks in the history {recovered:.2f} s after the link returned; {len(outage_and_after) - len(lost)} of "
          f"{len(outage_and_after)} up to 1 s ago; {duplicates} duplicate rows; the API resubscribed {resubscribed} "
          "time(s)")
    assert complete, f"{len(lost)} of {len(outage_and_after)} messages missing from the history: {lost[:20]}\n" + \
        cluster.log("api")[-3000:]
    assert duplicates == 0
    save_measurements("hosts_api_partition", {"partition_s": healed - cut, "published": len(during),
                                              "published_per_s": len(during) / (healed - cut),
                                              "with_tracks": len(outage), "complete_after_heal_s": recovered,
                                              "resubscribed": resubscribed})
