import pytest

from swarmtrack_shared.testing import local_router


@pytest.fixture
def router_endpoint():
    """A real zenoh router on a free loopback port, for one test."""
    with local_router() as endpoint:
        yield endpoint
