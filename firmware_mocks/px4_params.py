"""The PX4 mock's parameter table and PX4's byte-wise parameter encoding.

PX4 has INT32 and REAL32 parameters. On the wire every value travels in PARAM_VALUE/PARAM_SET's
float field; PX4 copies an INT32's four bytes into that float ("byte-wise" encoding, advertised by
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), so an integer 5 is *not* sent as 5.0.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from qmhil.link.codec import decode_param_value, encode_param_value, mavlink

__all__ = ["ParamSpec", "ParamTable", "decode_param_value", "encode_param_value"]

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    param_type: int
    default: float | int
    description: str = ""


class ParamTable:
    """Ordered, typed parameter store (index order = definition order)."""

    def __init__(self, specs: tuple[ParamSpec, ...], overrides: Mapping[str, float | int] | None = None) -> None:
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values: dict[str, float | int] = {s.name: s.default for s in specs}
        for name, value in (overrides or {}).items():
            if name not in self._specs:
                raise KeyError(f"unknown PX4 mock parameter {name!r}")
            self.set(name, value)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def get(self, name: str) -> float | int:
        return self._values[name]

    def get_float(self, name: str) -> float:
        return float(self._values[name])

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def set(self, name: str, value: float | int) -> None:
        spec = self._specs[name]
        self._values[name] = int(value) if spec.param_type == INT32 else float(value)
