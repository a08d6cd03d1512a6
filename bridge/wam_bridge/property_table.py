"""Firmware-dependent Barrett puck property ids.

A property's CAN id depends on the puck type and its firmware version VERS
(barrett_protocol.md §2). The ids come from ``data/barrett_property_ids.csv``
(libbarrett ``property_list.cpp``; provenance in ``data/README.md``).

>>> t = table_for(PuckKind.MOTOR, 162)
>>> t.id("MT"), t.id("P"), t.name(43)
(43, 48, 'MT')
"""

from __future__ import annotations

import csv
import functools
import io
import math
import re
from dataclasses import dataclass
from enum import Enum
from importlib import resources

from .errors import UnsupportedPropertyError

CSV_NAME = "barrett_property_ids.csv"

# Properties whose value is 32 bits wide: SET and GET replies carry 6 bytes
# (LB puck.cpp: a 32-bit property X takes two id slots, X and an unnamed X2).
WIDE_PROPERTIES = frozenset({"P", "DP", "E", "OT", "CT", "M", "JP", "JOFST", "PEN", "ECMAX", "ECMIN",
                             "UPSECS", "SN"})
# Synonyms in the firmware's own lists (barrett_protocol.md §2).
SYNONYMS = {"AP": "P", "T": "TORQ", "FET0": "B", "FET1": "TENSION"}


class PuckKind(Enum):
    """Puck types with their own property lists (LB puck.h PuckType)."""

    MONITOR = "monitor"  # bootloader firmware, STAT = 0 (RESET)
    SAFETY = "safety"
    MOTOR = "motor"
    FORCE_TORQUE = "forcetorque"
    UNKNOWN = "unknown"  # ids common to every firmware: VERS, ROLE, SN, ID, ERROR, STAT, ADDR, VALUE


# ROLE low 5 bits (barrett_protocol.md §3, LB puck.h).
ROLE_TATER, ROLE_GIMBALS, ROLE_SAFETY, ROLE_WRAPTOR, ROLE_TRIGGER, ROLE_BHAND, ROLE_FORCE = range(7)
ROLE_MASK = 0x1F


def kind_from_status(stat: int, role: int) -> PuckKind:
    """The property list a puck uses, from its STAT and ROLE (LB
    Puck::getEffectiveType): a puck in RESET runs the monitor firmware."""
    if stat == 0:
        return PuckKind.MONITOR
    r = role & ROLE_MASK
    if r in (ROLE_TATER, ROLE_BHAND, ROLE_WRAPTOR, ROLE_GIMBALS):
        return PuckKind.MOTOR
    if r == ROLE_SAFETY:
        return PuckKind.SAFETY
    if r == ROLE_FORCE:
        return PuckKind.FORCE_TORQUE
    return PuckKind.UNKNOWN


@dataclass(frozen=True)
class PropertyTable:
    """Name <-> id for one puck kind and firmware version range."""

    kind: PuckKind
    column: str
    vers_range: tuple[float, float]
    ids: dict[str, int]

    @functools.cached_property
    def names(self) -> dict[int, str]:
        out: dict[int, str] = {}
        for name, i in sorted(self.ids.items()):
            if name in SYNONYMS:
                continue  # id -> the canonical name
            out.setdefault(i, name)
        return out

    def id(self, name: str) -> int:
        """The CAN id of property ``name``; UnsupportedPropertyError if this
        puck kind and firmware have no such property."""
        key = name.upper()
        try:
            return self.ids[key]
        except KeyError:
            raise UnsupportedPropertyError(
                f"property {name!r} is not supported by {self.kind.value} firmware "
                f"{self._range_text()} (table column {self.column!r})") from None

    def has(self, name: str) -> bool:
        return name.upper() in self.ids

    def name(self, prop_id: int) -> str | None:
        return self.names.get(prop_id)

    def wide(self, name: str) -> bool:
        return SYNONYMS.get(name.upper(), name.upper()) in WIDE_PROPERTIES

    def _range_text(self) -> str:
        lo, hi = self.vers_range
        if self.kind in (PuckKind.MONITOR, PuckKind.FORCE_TORQUE, PuckKind.UNKNOWN):
            return "(any version)"
        if math.isinf(hi):
            return f"VERS >= {int(lo)}"
        return f"VERS {int(lo)}-{int(hi)}"


_COL = re.compile(r"^(motor|safety)_vers_(?:<(\d+)|>=(\d+)|(\d+)-(\d+)|(\d+))$")


def _parse_column(col: str) -> tuple[PuckKind, tuple[float, float]]:
    m = _COL.match(col)
    if m:
        kind = PuckKind(m.group(1))
        if m.group(2):
            return kind, (0, int(m.group(2)) - 1)
        if m.group(3):
            return kind, (int(m.group(3)), math.inf)
        if m.group(6):
            return kind, (int(m.group(6)), int(m.group(6)))
        return kind, (int(m.group(4)), int(m.group(5)))
    fixed = {"forcetorque": PuckKind.FORCE_TORQUE, "monitor": PuckKind.MONITOR, "unknown_any": PuckKind.UNKNOWN}
    if col in fixed:
        return fixed[col], (0, math.inf)
    raise ValueError(f"{CSV_NAME}: unknown column {col!r}")


@functools.lru_cache(maxsize=1)
def load_tables() -> tuple[PropertyTable, ...]:
    """Every column of the CSV as a PropertyTable."""
    text = resources.files("wam_bridge").joinpath("data", CSV_NAME).read_text()
    rows = [r for r in csv.reader(io.StringIO(text)) if r and not r[0].startswith("#")]
    header, body = rows[0], rows[1:]
    if header[0] != "property":
        raise ValueError(f"{CSV_NAME}: first column must be 'property', got {header[0]!r}")
    tables = []
    for c, col in enumerate(header[1:], start=1):
        kind, rng = _parse_column(col)
        ids = {}
        for r in body:
            v = int(r[c])
            if v >= 0:
                ids[r[0].upper()] = v
        tables.append(PropertyTable(kind, col, rng, ids))
    return tuple(tables)


def table_for(kind: PuckKind, vers: int) -> PropertyTable:
    """The table for a puck of ``kind`` running firmware ``vers``."""
    for t in load_tables():
        if t.kind is kind and t.vers_range[0] <= vers <= t.vers_range[1]:
            return t
    raise UnsupportedPropertyError(f"no property table for {kind.value} firmware VERS {vers}")
