"""Settings helpers: every service builds its settings with ``build_settings`` at start-up.

Each service has one pydantic-settings class with its own env prefix (``SWARMTRACK_<SERVICE>_``),
nested blocks addressed with ``__`` (``SWARMTRACK_TRACKER_BUS__CONNECT='["tcp/127.0.0.1:7447"]'``)
and unknown fields refused. Settings are built by a function, never at import, so tests and the
launcher can pass overrides.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TypeVar

from pydantic import ValidationError
from pydantic_settings import BaseSettings

S = TypeVar("S", bound=BaseSettings)


def load_mapping(path: str | Path):
    """The content of a JSON or YAML file (by suffix); the caller validates it."""
    path = Path(path)
    text = path.read_text()
    if path.suffix.lower() in {".yaml", ".yml"}:
        import yaml

        return yaml.safe_load(text)
    return json.loads(text)


class ConfigError(ValueError):
    """Invalid configuration; the message names the field and the env variable."""


def build_settings(cls: type[S], environ: Mapping[str, str] | None = None, **overrides) -> S:
    """Build ``cls`` from the environment plus keyword overrides, with errors that name the field.

    pydantic-settings silently ignores env variables that carry the prefix but name no field;
    a typo there would be a silent misconfiguration, so they are refused here.
    """
    env = os.environ if environ is None else environ
    prefix = (cls.model_config.get("env_prefix") or "").upper()
    if prefix:
        known = {name.upper() for name in cls.model_fields}
        for var in env:
            if var.upper().startswith(prefix):
                field = var[len(prefix):].split("__", 1)[0].upper()
                if field not in known:
                    raise ConfigError(f"{var}: unknown setting {field.lower()!r} for {cls.__name__} "
                                      f"(known: {', '.join(sorted(f.lower() for f in known))})")
    saved = None
    if environ is not None:  # pydantic-settings reads os.environ; swap it in for the call
        saved = dict(os.environ)
        os.environ.clear()
        os.environ.update(environ)
    try:
        return cls(**overrides)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"])
            env_name = prefix + "__".join(str(p).upper() for p in err["loc"])
            lines.append(f"{loc} ({env_name}): {err['msg']}")
        raise ConfigError(f"invalid {cls.__name__}: " + "; ".join(lines)) from None
    finally:
        if saved is not None:
            os.environ.clear()
            os.environ.update(saved)
