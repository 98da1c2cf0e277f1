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
import types
import typing
from typing import TypeVar

from pydantic import BaseModel, ValidationError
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


def _model_classes(annotation) -> list[type[BaseModel]] | None:
    """The pydantic models a field may hold (several for a union); None for a value of another kind."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    args = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
    if typing.get_origin(annotation) is typing.Annotated:
        return _model_classes(args[0])
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        models = [m for arg in args for m in (_model_classes(arg) or [])]
        return models or None
    return None


def _unknown_path(cls: type[BaseModel], parts: list[str]) -> str | None:
    """Why the nested field path ``parts`` names no setting of ``cls``, or None when it does."""
    models, walked = [cls], []
    for depth, part in enumerate(parts):
        fields = {name.lower(): field for model in models for name, field in model.model_fields.items()}
        if part not in fields:
            where = cls.__name__ + "".join(f".{name}" for name in walked)
            return (f"unknown setting {'.'.join(walked + [part])!r} for {cls.__name__} "
                    f"(known in {where}: {', '.join(sorted(fields))})")
        walked.append(part)
        annotation = fields[part].annotation
        if depth + 1 < len(parts):
            origin = typing.get_origin(annotation)
            if origin in (dict, Mapping) or annotation is dict:
                return None  # the rest names keys of a mapping, which any name may be
            models = _model_classes(annotation)
            if models is None:
                return f"{'.'.join(walked)!r} of {cls.__name__} is a single value and has no field {parts[depth + 1]!r}"
    return None


def build_settings(cls: type[S], environ: Mapping[str, str] | None = None, **overrides) -> S:
    """Build ``cls`` from the environment plus keyword overrides, with errors that name the field.

    pydantic-settings silently ignores env variables that carry the prefix but name no field;
    a typo there would be a silent misconfiguration, so they are refused here.
    """
    env = os.environ if environ is None else environ
    prefix = (cls.model_config.get("env_prefix") or "").upper()
    delimiter = cls.model_config.get("env_nested_delimiter") or None
    if prefix:
        for var in env:
            if var.upper().startswith(prefix):
                parts = var[len(prefix):].split(delimiter) if delimiter else [var[len(prefix):]]
                problem = _unknown_path(cls, [part.lower() for part in parts])
                if problem is not None:
                    raise ConfigError(f"{var}: {problem}")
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
