"""The OpenAPI document is what the running server does: schemathesis, with every check, finds
no failure across the whole schema of the default (loopback, no key) service, over real HTTP to
uvicorn with tracks, a preview and stats on a real zenoh router; and the document declares the
key exactly when one is configured.

Guards issue 15: the schema required X-API-Key on every route while a keyless service accepted
requests without it (ST401/ST203/ST201), schema-valid cursors and parameter pairs were refused
with 422 (ST202), and schemathesis rejected a response schema as invalid OpenAPI 3.1.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, client_settings, local_router

from swarmtrack_api.app import create_app
from swarmtrack_api.settings import ApiSettings

pytestmark = pytest.mark.timeout(120)
SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")


def test_security_is_declared_only_with_a_key():
    """No key: no security scheme, no operation asks for one or documents 401. A key: every data
    operation requires it (the event stream as header or ?key=), probes never do."""
    open_doc = create_app(ApiSettings()).openapi()
    keyed_doc = create_app(ApiSettings(api_key="contract-" + "k" * 16)).openapi()
    open_ops = [op for item in open_doc["paths"].values() for op in item.values()]
    assert "securitySchemes" not in open_doc.get("components", {})
    assert not [op["operationId"] for op in open_ops if "security" in op or "401" in op["responses"]]
    for path, item in keyed_doc["paths"].items():
        for op in item.values():
            probe = path in ("/health", "/live", "/ready")
            assert ("security" in op) is not probe and ("401" in op["responses"]) is not probe, path
    sse = keyed_doc["paths"]["/api/v1/stream/sse"]["get"]
    assert sse["security"] == [{"APIKeyHeader": []}, {"APIKeyQuery": []}]
    assert "text/event-stream" in sse["responses"]["200"]["content"]
    assert '"prefixItems"' not in str(open_doc).replace("'", '"')  # fixed lengths as items + min/maxItems


@pytest.fixture(scope="module")
def live_api(tmp_path_factory, serve, tracks_publisher, feed_tracks, make_track, make_tracks_msg, make_image):
    """The default service (no key) with history on two rigs, a preview, a service's stats, and
    rig0 tracks arriving at 50 Hz (so that event-stream reads end quickly); yields the base URL."""
    with local_router() as endpoint:
        settings = build_settings(ApiSettings, environ={}, bus=client_settings(endpoint),
                                  db_path=tmp_path_factory.mktemp("contract") / "history.sqlite3",
                                  writer={"flush_interval_s": 0.05}, stale_after_s=None)
        with serve(settings) as base, client_session(endpoint) as session:
            publisher = tracks_publisher(session)
            publisher.wait_matched("rig1")
            for seq in range(5):
                publisher.publish(make_tracks_msg("rig1", seq, seq * 0.04, [
                    make_track(i + 1, position=(0.1 * seq, 0.2 * i, 1.0), t=seq * 0.04)
                    .model_copy(update={"box_left": (10.0, 20.0, 40.0, 35.0)}) for i in range(3)]))
            publisher.wait_matched_key(keys.preview("rig0"))
            publisher.publish_preview("rig0", 4, 0.16, make_image(800, 800),
                                      [schemas.Detection(box=(10, 20, 40, 35), score=0.8)])
            stats_key = keys.stats("rig0", "tracker", "tracker-1")
            publisher.wait_matched_key(stats_key)
            publisher.put(stats_key, *schemas.encode(schemas.ServiceStats(
                rig_id="rig0", seq=0, capture_time_s=100.0, producer="tracker-1", service="tracker",
                uptime_s=1.0, counters={"tracks.published": 50}, latency={})))
            with feed_tracks(publisher, "rig0", period_s=0.02):
                assert wait_for(lambda: httpx.get(f"{base}/health").json()["db_rows"] >= 30, 15.0)
                assert wait_for(lambda: httpx.get(f"{base}/api/v1/rigs/rig0/preview").status_code == 200, 15.0)
                yield base


def test_schemathesis_finds_no_failure(live_api):
    """``schemathesis run --checks all`` over the whole schema, bounded and seeded: 0 failures,
    0 errors (a schema it cannot use is an error)."""
    # One worker: schemathesis threads compiling at once have hit a CPython AST bug (SystemError).
    command = [str(SCHEMATHESIS), "run", f"{live_api}/openapi.json", "--checks", "all", "--max-examples", "8",
               "--seed", "15", "--request-timeout", "2", "--no-color"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=100)
    summary = result.stdout[-6000:]
    assert result.returncode == 0, summary
    totals = summary.rstrip().splitlines()[-1]  # e.g. "=== 1 warning in 31.69s ===" or "=== 3 failures, ..."
    assert "passed" in summary and not re.search(r"\d+ (failure|error)", totals), summary
