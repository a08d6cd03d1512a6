"""Graspable objects: convex parts (:mod:`.parts`), one object's
specification (:mod:`.spec`) and the library (:mod:`.library`)."""

from .library import OBJECTS
from .parts import Part
from .spec import FAMILIES, MARKER_OFFSET, ObjectSpec

__all__ = ["FAMILIES", "MARKER_OFFSET", "OBJECTS", "ObjectSpec", "Part"]
