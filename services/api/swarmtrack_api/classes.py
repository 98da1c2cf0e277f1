"""Object classes as the API speaks of them: names on the wire (``"bird"``), ids
(``swarmtrack_shared.schemas.OBJECT_CLASSES`` indices) inside, and the ``?class=`` filter that
every track route takes (drone by default: the class the system is for).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AfterValidator, WithJsonSchema
from swarmtrack_shared.schemas import ALL_CLASSES, DRONE_CLASS, OBJECT_CLASSES, class_ids  # noqa: F401 (the routes' class_ids: parsed in the shared contract, as monocular mode parses --class)

#: A class name, as the public models write it (the enum follows OBJECT_CLASSES).
ObjectClassName = Literal[OBJECT_CLASSES]  # type: ignore[valid-type]  (a tuple subscript: its members)

ALL = ALL_CLASSES
DEFAULT_CLASSES = (OBJECT_CLASSES[DRONE_CLASS],)
_NAME = "|".join(OBJECT_CLASSES)
#: One ``?class=`` value: ``all``, or class names joined by commas. Exact lower-case names only, so
#: that the pattern the OpenAPI document shows is exactly what is accepted.
CLASS_VALUE_PATTERN = rf"^({ALL}|({_NAME})(,({_NAME}))*)$"
CLASS_QUERY_DESCRIPTION = (f"object classes: {', '.join(OBJECT_CLASSES)}, a comma list of them (bird,airplane) "
                           f"or {ALL}; repeated values add up")


def _known(value: str) -> str:
    """One ``?class=`` value checked name by name, so that the 422 names the known classes."""
    if value != ALL:
        for name in value.split(","):
            if name not in OBJECT_CLASSES:
                raise ValueError(f"unknown object class {name!r}: known are {', '.join(OBJECT_CLASSES)}, or {ALL}")
    return value


#: One value of a ``?class=`` parameter: checked by ``_known`` (whose error names the classes),
#: documented by its pattern.
ClassValue = Annotated[str, AfterValidator(_known),
                       WithJsonSchema({"type": "string", "pattern": CLASS_VALUE_PATTERN,
                                       "examples": ["drone", "bird,airplane", ALL]})]
#: A ``?class=`` parameter: repeatable, the values adding up.
ClassValues = tuple[ClassValue, ...]


def keeps(selection: tuple[int, ...] | None, class_id: int) -> bool:
    """Whether a selection of ``class_ids`` keeps an object of ``class_id``."""
    return selection is None or class_id in selection
