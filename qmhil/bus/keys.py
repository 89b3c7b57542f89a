"""Zenoh key expressions of one team (DESIGN §4), and their inverse for the recorder.

Layout (``<team>`` is the scenario's ``team.name``; ``<i>`` the 0-based vehicle index)::

    qmhil/<team>/object/state            plant (mocap) → supervisor
    qmhil/<team>/object/reference        supervisor → recorder
    qmhil/<team>/vehicle/<i>/setpoint    supervisor → agent i
    qmhil/<team>/vehicle/<i>/status      agent i → supervisor
    qmhil/<team>/vehicle/<i>/params      agent i → recorder (autopilot parameters read back)
    qmhil/<team>/vehicle/<i>/ft          F/T sensor (plant) → agent i
    qmhil/<team>/vehicle/<i>/arm/state   arm encoders (plant) → agent i
    qmhil/<team>/vehicle/<i>/arm/command agent i → arm drives (plant)
    qmhil/<team>/vehicle/<i>/mavlink     agent i → recorder (its MAVLink link's frames, a batch per tick)
    qmhil/<team>/supervisor/allocation   supervisor → recorder
    qmhil/<team>/plant/truth             plant → recorder (SITL ground truth)
    qmhil/<team>/alive/<role>/<i>        liveliness tokens (role: supervisor, agent, plant, recorder, router)

ACLs match by inclusion, so a vehicle's companion computer can be limited to ``qmhil/<team>/vehicle/<i>/**``
plus the liveliness space.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROLES", "TeamKeys", "KeyInfo"]

ROLES = ("supervisor", "agent", "plant", "recorder", "router")
_FORBIDDEN = set("*$?#/ ")


@dataclass(frozen=True)
class KeyInfo:
    """What a concrete key denotes."""

    kind: str
    """Message kind, a key of :data:`qmhil.bus.messages.MESSAGE_TYPES` (``"vehicle/setpoint"``)."""
    vehicle: int | None
    topic: str
    """The key without the ``qmhil/<team>/`` prefix (the recording's topic name, as in ``qmhil run``)."""


@dataclass(frozen=True)
class TeamKeys:
    team: str

    def __post_init__(self) -> None:
        if not self.team or any(c in _FORBIDDEN for c in self.team) or self.team.startswith("@"):
            raise ValueError(f"team name {self.team!r} cannot be a key-expression chunk")

    @property
    def prefix(self) -> str:
        return f"qmhil/{self.team}"

    def all(self) -> str:
        return f"{self.prefix}/**"

    def object_state(self) -> str:
        return f"{self.prefix}/object/state"

    def object_reference(self) -> str:
        return f"{self.prefix}/object/reference"

    def setpoint(self, i: int) -> str:
        return self._vehicle(i, "setpoint")

    def status(self, i: int) -> str:
        return self._vehicle(i, "status")

    def params(self, i: int) -> str:
        return self._vehicle(i, "params")

    def ft(self, i: int) -> str:
        return self._vehicle(i, "ft")

    def arm_state(self, i: int) -> str:
        return self._vehicle(i, "arm/state")

    def arm_command(self, i: int) -> str:
        return self._vehicle(i, "arm/command")

    def allocation(self) -> str:
        return f"{self.prefix}/supervisor/allocation"

    def plant_truth(self) -> str:
        return f"{self.prefix}/plant/truth"

    def alive(self, role: str, i: int = 0) -> str:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} (known: {', '.join(ROLES)})")
        return f"{self.prefix}/alive/{role}/{int(i)}"

    def alive_all(self, role: str | None = None) -> str:
        return f"{self.prefix}/alive/{role}/*" if role else f"{self.prefix}/alive/**"

    def parse(self, key: str) -> KeyInfo | None:
        """Kind, vehicle and topic of a data key of this team; None for liveliness or foreign keys."""
        head = self.prefix + "/"
        if not key.startswith(head):
            return None
        topic = key[len(head) :]
        parts = topic.split("/")
        if parts[0] == "vehicle" and len(parts) >= 3 and parts[1].isdigit():
            kind = "vehicle/" + "/".join(parts[2:])
            return KeyInfo(kind, int(parts[1]), topic)
        if parts[0] == "alive":
            return None
        return KeyInfo(topic, None, topic)

    def parse_alive(self, key: str) -> tuple[str, int] | None:
        """(role, index) of a liveliness key of this team."""
        head = self.prefix + "/alive/"
        if not key.startswith(head):
            return None
        parts = key[len(head) :].split("/")
        if len(parts) != 2 or not parts[1].isdigit():
            return None
        return parts[0], int(parts[1])

    def _vehicle(self, i: int, leaf: str) -> str:
        if i < 0:
            raise ValueError("vehicle index must be ≥ 0")
        return f"{self.prefix}/vehicle/{int(i)}/{leaf}"
