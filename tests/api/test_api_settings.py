"""ApiSettings from the environment: safe defaults, and errors that name the field."""

from __future__ import annotations

import pytest
from swarmtrack_shared.settings import ConfigError, build_settings

from swarmtrack_api.settings import ApiSettings


def test_defaults_are_safe():
    """Loopback bind, port 8000, every rig, history kept, no key needed on loopback."""
    settings = build_settings(ApiSettings, environ={})
    assert (settings.host, settings.port, settings.rigs, settings.api_key) == ("127.0.0.1", 8000, None, None)
    assert settings.retention.max_age_s is None and settings.retention.max_rows is None
    assert settings.bus.connect == ["tcp/127.0.0.1:7447"]


def test_env_values_and_nested_blocks_are_read(tmp_path):
    """Plain, JSON and ``__``-nested variables reach their fields."""
    settings = build_settings(ApiSettings, environ={
        "SWARMTRACK_API_PORT": "8123",
        "SWARMTRACK_API_DB_PATH": str(tmp_path / "h.sqlite3"),
        "SWARMTRACK_API_RIGS": '["rig0", "rig-b"]',
        "SWARMTRACK_API_WRITER__FLUSH_INTERVAL_S": "0.5",
        "SWARMTRACK_API_RETENTION__MAX_ROWS": "1000",
        "SWARMTRACK_API_BUS__CONNECT": '["tcp/127.0.0.1:7500"]',
    })
    assert settings.port == 8123 and settings.db_path == tmp_path / "h.sqlite3"
    assert settings.rigs == ["rig0", "rig-b"]
    assert settings.writer.flush_interval_s == 0.5 and settings.retention.max_rows == 1000
    assert settings.bus.connect == ["tcp/127.0.0.1:7500"]


@pytest.mark.parametrize(("var", "value", "named"), [
    ("SWARMTRACK_API_PORT", "abc", "SWARMTRACK_API_PORT"),
    ("SWARMTRACK_API_PORT", "70000", "SWARMTRACK_API_PORT"),
    ("SWARMTRACK_API_STALE_AFTER_S", "-1", "SWARMTRACK_API_STALE_AFTER_S"),
    ("SWARMTRACK_API_RIGS", '["bad rig"]', "SWARMTRACK_API_RIGS"),
    ("SWARMTRACK_API_WRITER__FLUSH_ROWS", "0", "SWARMTRACK_API_WRITER__FLUSH_ROWS"),
    ("SWARMTRACK_API_WRITER__NOPE", "1", "nope"),
    ("SWARMTRACK_API_BUS__CONNECT", '["tcp/10.0.0.1:7447"]', "allow_remote"),
])
def test_bad_values_name_the_field(var, value, named):
    """A wrong value is refused with a message that names the variable or the field."""
    with pytest.raises(ConfigError, match=named):
        build_settings(ApiSettings, environ={var: value})


def test_unknown_variable_is_refused():
    """A typo in a SWARMTRACK_API_ variable is an error, not a silently ignored setting."""
    with pytest.raises(ConfigError, match="SWARMTRACK_API_PROT"):
        build_settings(ApiSettings, environ={"SWARMTRACK_API_PROT": "8000"})


def test_off_loopback_needs_an_api_key():
    """Binding beyond loopback without api_key is refused; with a long enough key it is allowed."""
    with pytest.raises(ConfigError, match="api_key"):
        build_settings(ApiSettings, environ={"SWARMTRACK_API_HOST": "0.0.0.0"})
    with pytest.raises(ConfigError, match="API_KEY"):
        build_settings(ApiSettings, environ={"SWARMTRACK_API_HOST": "0.0.0.0", "SWARMTRACK_API_API_KEY": "short"})
    settings = build_settings(ApiSettings, environ={"SWARMTRACK_API_HOST": "0.0.0.0",
                                                    "SWARMTRACK_API_API_KEY": "k" * 32})
    assert settings.api_key.get_secret_value() == "k" * 32
    assert "k" * 32 not in repr(settings)  # the key never shows in logs of the settings
