"""The history backends every history test runs on: ``@on_both_backends`` over a test that uses
``make_history`` or ``api_settings`` (tests/api/conftest.py) runs it once on a SQLite file and
once on a new database of the tests' PostgreSQL server."""

import pytest

HISTORY_BACKENDS = ("sqlite", "postgresql")
on_both_backends = pytest.mark.parametrize("history_backend", HISTORY_BACKENDS, indirect=True)
