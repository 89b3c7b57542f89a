"""In-memory datagram links, so an in-process runner can wire sans-IO endpoints without sockets.

:class:`DatagramPipe` is two FIFO queues of datagrams (a→b, b→a) with optional per-direction fault
filters (drop, duplicate, corrupt, reorder: any ``bytes -> list[bytes]``). :class:`LoopbackLink`
connects an agent-like endpoint (``receive(bytes, now_ns)``, ``outbox() -> list[bytes]``) to an
autopilot-like one (``receive(bytes, now_ns, endpoint)``, ``outbox() -> list[(endpoint, bytes)]``)
on one autopilot endpoint name; the autopilot's datagrams for other endpoints are kept in
``LoopbackLink.other`` for the caller to route.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

__all__ = ["AgentEndpoint", "AutopilotEndpoint", "DatagramPipe", "Fault", "LoopbackLink"]

Fault = Callable[[bytes], list[bytes]]
"""Maps one datagram to what is delivered instead ([] drops it, [d, d] duplicates it, ...)."""


class AgentEndpoint(Protocol):
    def receive(self, datagram: bytes, now_ns: int) -> None: ...
    def outbox(self) -> list[bytes]: ...


class AutopilotEndpoint(Protocol):
    def receive(self, datagram: bytes, now_ns: int, endpoint: str = ...) -> None: ...
    def outbox(self) -> list[tuple[str, bytes]]: ...


@dataclass
class DatagramPipe:
    fault_ab: Fault | None = None
    fault_ba: Fault | None = None
    ab: deque[bytes] = field(default_factory=deque)
    ba: deque[bytes] = field(default_factory=deque)
    sent_ab: int = 0
    sent_ba: int = 0

    def put_ab(self, datagram: bytes) -> None:
        self.sent_ab += 1
        if self.fault_ab is None:
            self.ab.append(datagram)
        else:
            self.ab.extend(self.fault_ab(datagram))

    def put_ba(self, datagram: bytes) -> None:
        self.sent_ba += 1
        if self.fault_ba is None:
            self.ba.append(datagram)
        else:
            self.ba.extend(self.fault_ba(datagram))

    def take_ab(self) -> list[bytes]:
        out = list(self.ab)
        self.ab.clear()
        return out

    def take_ba(self) -> list[bytes]:
        out = list(self.ba)
        self.ba.clear()
        return out


class LoopbackLink:
    """Agent (side a) ↔ autopilot (side b, on ``endpoint``) through a :class:`DatagramPipe`."""

    def __init__(
        self,
        agent: AgentEndpoint,
        autopilot: AutopilotEndpoint,
        endpoint: str = "api",
        pipe: DatagramPipe | None = None,
    ) -> None:
        self.agent = agent
        self.autopilot = autopilot
        self.endpoint = endpoint
        self.pipe = pipe if pipe is not None else DatagramPipe()
        self.other: list[tuple[str, bytes]] = []
        self.enabled = True
        """False drops everything both ways (a cut link)."""

    def pump(self, now_ns: int) -> int:
        """Move queued datagrams both ways once; returns how many were delivered."""
        for d in self.agent.outbox():
            if self.enabled:
                self.pipe.put_ab(d)
        for ep, d in self.autopilot.outbox():
            if ep == self.endpoint:
                if self.enabled:
                    self.pipe.put_ba(d)
            else:
                self.other.append((ep, d))
        n = 0
        for d in self.pipe.take_ab():
            self.autopilot.receive(d, now_ns, self.endpoint)
            n += 1
        for d in self.pipe.take_ba():
            self.agent.receive(d, now_ns)
            n += 1
        return n
