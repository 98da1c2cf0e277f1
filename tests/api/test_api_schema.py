"""Property-based checks of every HTTP operation against the app's own OpenAPI schema
(schemathesis), over real HTTP to the app under uvicorn on loopback, with data on the bus so
that the responses carry content: no 5xx, documented status codes, content types and headers,
bodies that match their response models, and invalid input (negative mode) rejected with 4xx.

Examples are bounded and derandomized per operation, so the run is reproducible and stays short.
"""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.config import SchemathesisConfig
from schemathesis.generation.modes import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance, negative_data_rejection, response_headers_conformance, response_schema_conformance,
    status_code_conformance,
)
from swarmtrack_shared import keys, schemas
from swarmtrack_shared.bus import wait_for
from swarmtrack_shared.settings import build_settings
from swarmtrack_shared.testing import client_session, client_settings, local_router

from swarmtrack_api.app import create_app
from swarmtrack_api.settings import ApiSettings

pytestmark = pytest.mark.timeout(120)
KEY = "schema-" + "k" * 25  # the documented X-API-Key security is enforced, as it is off loopback
EXAMPLES = {GenerationMode.POSITIVE: 50, GenerationMode.NEGATIVE: 30}
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance]
# The schema is the app's own (keyed, as the server below); building the app opens nothing, so the
# operations are known at collection.
# Negative mode needs something to break: a parameter or the documented key.
OPERATIONS = [(path, method.upper(), mode)
              for path, item in sorted(create_app(ApiSettings(api_key=KEY)).openapi()["paths"].items())
              for method, operation in item.items()
              for mode in GenerationMode
              if mode is GenerationMode.POSITIVE or operation.get("parameters") or operation.get("security")
              # An event stream never ends and no data flows here: test_api_contract runs it with a live feed.
              if "text/event-stream" not in operation["responses"].get("200", {}).get("content", {})]


@pytest.fixture(scope="module")
def seeded_api(tmp_path_factory, serve, tracks_publisher, make_track, make_tracks_msg, make_image):
    """The API on a real router, holding tracks of two rigs (history and current), a preview and a
    service's stats; yields (base URL, schemathesis schema)."""
    with local_router() as endpoint:
        settings = build_settings(ApiSettings, environ={}, bus=client_settings(endpoint),
                                  db_path=tmp_path_factory.mktemp("schema") / "history.sqlite3",
                                  writer={"flush_interval_s": 0.05}, stale_after_s=None, api_key=KEY)
        with serve(settings) as base, client_session(endpoint) as session:
            publisher = tracks_publisher(session)
            for rig in ("rig0", "rig1"):
                publisher.wait_matched(rig)
                for seq in range(5):
                    # track 3 a bird: responses carry every class the schema allows, not only drones
                    tracks = [make_track(i + 1, position=(0.1 * seq, 0.2 * i, 1.0), velocity=(1.0 - i, 0.0, 0.0),
                                         t=seq * 0.04, object_class="bird" if i == 2 else "drone", class_score=0.75)
                              .model_copy(update={"box_left": (10.0, 20.0, 40.0, 35.0)}) for i in range(3)]
                    publisher.publish(make_tracks_msg(rig, seq, seq * 0.04, tracks))
            publisher.wait_matched_key(keys.preview("rig0"))
            publisher.publish_preview("rig0", 4, 0.16, make_image(800, 800), [schemas.Detection(box=(10, 20, 40, 35),
                                                                                               score=0.8)])
            stats_key = keys.stats("rig0", "tracker", "tracker-1")
            publisher.wait_matched_key(stats_key)
            histogram = schemas.LatencyHistogram(bounds_ms=(1.0, 5.0), counts=(3, 4), count=5, sum_ms=12.0)
            for seq, uptime in enumerate((1.0, 3.0)):
                publisher.put(stats_key, *schemas.encode(schemas.ServiceStats(
                    rig_id="rig0", seq=seq, capture_time_s=100.0 + uptime, producer="tracker-1", service="tracker",
                    uptime_s=uptime, counters={"tracks.published": 50 * seq, "tracks.alive": 3},
                    latency={"track": histogram})))
            auth = {"X-API-Key": KEY}
            assert wait_for(lambda: httpx.get(f"{base}/health").json()["db_rows"] == 30, 15.0)
            assert wait_for(lambda: httpx.get(f"{base}/api/v1/services", headers=auth).json()["count"] == 1, 15.0)
            assert wait_for(lambda: httpx.get(f"{base}/api/v1/rigs/rig0/preview", headers=auth).status_code == 200,
                            15.0)
            # The key through the schema's own security scheme, so negative mode can also leave it out.
            config = SchemathesisConfig.from_dict({"auth": {"openapi": {"APIKeyHeader": {"api_key": KEY}}}})
            yield base, schemathesis.openapi.from_url(f"{base}/openapi.json", config=config)


@pytest.mark.parametrize(("path", "method", "mode"), OPERATIONS, ids=[f"{m} {p} {g}" for p, m, g in OPERATIONS])
def test_operation_conforms_to_its_schema(seeded_api, path, method, mode):
    """Generated requests to this operation never get a 5xx and each response matches what the
    schema documents; in negative mode, requests that break the schema are refused with a 4xx."""
    base, schema = seeded_api
    operation = schema[path][method]
    checks = CHECKS + ([negative_data_rejection] if mode is GenerationMode.NEGATIVE else [])

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=EXAMPLES[mode], deadline=None, database=None, derandomize=True,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    def check(case):
        case.call_and_validate(base_url=base, checks=checks, timeout=10)

    check()
