import itertools
import os

import pytest

from swarmtrack_shared.testing import local_router
from swarmtrack_shared.testing_postgres import PostgresServer


def pytest_sessionstart(session):
    """Load the tracker's compiled steps (numba) before any test: a first compile on this machine,
    or after an edit of a compiled function, takes seconds, and in a service a test starts it
    would count against the test's readiness timeouts."""
    from swarmtrack_tracker.core import Tracker3D

    Tracker3D()


@pytest.fixture
def router_endpoint():
    """A real zenoh router on a free loopback port, for one test."""
    with local_router() as endpoint:
        yield endpoint


_DATABASES = itertools.count()  # each test's database a name of its own


@pytest.fixture(scope="session")
def postgres_server():
    """A real PostgreSQL server of the tests' own (temp dir, 127.0.0.1, a free port), for the session.
    Without the server binaries the tests that need it skip and say why; CI sets
    SWARMTRACK_REQUIRE_POSTGRES=1, which fails them instead."""
    try:
        server = PostgresServer()
    except FileNotFoundError as exc:
        if os.environ.get("SWARMTRACK_REQUIRE_POSTGRES") == "1":
            pytest.fail(str(exc))
        pytest.skip(str(exc))
    server.start()
    try:
        yield server
    finally:
        server.remove()


@pytest.fixture
def postgres_url(postgres_server, request):
    """A new empty database on the session's server, for one test."""
    name = "t_" + "".join(c if c.isalnum() else "_" for c in request.node.name.lower())[:40] + f"_{next(_DATABASES)}"
    return postgres_server.create_database(name)

