"""PX4 custom-mode layout as seen in HEARTBEAT.custom_mode and DO_SET_MODE.

``custom_mode`` = reserved (bits 0–15) | main mode (bits 16–23) | sub mode (bits 24–31); OFFBOARD is
``6 << 16 == 393216``. DO_SET_MODE instead carries them as separate small numbers:
param1 = base mode (with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2 = main mode, param3 = sub mode.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "Px4AutoSubMode",
    "Px4MainMode",
    "custom_mode",
    "describe_custom_mode",
    "main_mode_of",
    "sub_mode_of",
]


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode for a PX4 main/sub mode."""
    return ((int(main) & 0xFF) << 16) | ((int(sub) & 0xFF) << 24)


def main_mode_of(custom: int) -> int:
    return (int(custom) >> 16) & 0xFF


def sub_mode_of(custom: int) -> int:
    return (int(custom) >> 24) & 0xFF


def describe_custom_mode(custom: int) -> str:
    """Human-readable PX4 mode name, e.g. ``OFFBOARD`` or ``AUTO.LOITER``."""
    main, sub = main_mode_of(custom), sub_mode_of(custom)
    try:
        name = Px4MainMode(main).name
    except ValueError:
        return f"UNKNOWN({main}.{sub})"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return name
