"""The autopilot link an agent process drives, and how a backend is chosen.

:class:`AutopilotLink` is the small surface :mod:`qmhil.procs.agent` uses: datagrams in
(:meth:`~AutopilotLink.receive`), datagrams out (:meth:`~AutopilotLink.outbox`), a tick from the control
loop, a :class:`~qmhil.link.mavlink_link.Telemetry` snapshot, attitude + normalised-thrust setpoints and
the land/hold requests of the safety logic. The agent owns the UDP socket and the clock (the shared
clock of its device messages); a backend only turns bytes into state and setpoints into bytes.

Backends (:data:`BACKENDS`, ``qmhil agent --autopilot-backend NAME``):

* ``pymavlink`` (default): :class:`~qmhil.link.mavlink_link.AgentLink`, our sans-IO MAVLink endpoint.
* ``mavsdk``: :class:`~qmhil.link.mavsdk_backend.MavsdkLink`, MAVSDK 4.x (native library, offboard
  attitude) fed through a raw connection, so the same socket and loop carry it.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from typing import Protocol

from numpy.typing import ArrayLike

from qmhil.link.mavlink_link import AgentLink, AgentLinkConfig, LinkState, Telemetry

__all__ = ["BACKENDS", "AutopilotLink", "open_autopilot_link"]

BACKENDS = ("pymavlink", "mavsdk")


class AutopilotLink(Protocol):
    """What the agent process needs from its link to the autopilot (times: the agent's clock, ns)."""

    @property
    def state(self) -> LinkState: ...

    @property
    def setpoints_sent(self) -> int: ...

    @property
    def setpoints_refused(self) -> int: ...

    @property
    def last_error(self) -> str | None: ...

    def receive(self, datagram: bytes, now_ns: int) -> None: ...

    def tick(self, now_ns: int) -> None: ...

    def outbox(self) -> list[bytes]: ...

    def telemetry(self, now_ns: int) -> Telemetry: ...

    def link_healthy(self, now_ns: int) -> bool: ...

    def engage(self, now_ns: int) -> None: ...

    def send_attitude_target(self, now_ns: int, q_W_B_desired: ArrayLike, thrust_norm: float,
                             yaw_rate: float | None = None) -> bool: ...

    def request_land(self, now_ns: int) -> None: ...

    def request_hold(self, now_ns: int) -> None: ...


def open_autopilot_link(backend: str, config: AgentLinkConfig) -> AbstractContextManager[AutopilotLink]:
    """The link for ``backend`` (one of :data:`BACKENDS`) as a context manager that releases it."""
    if backend == "pymavlink":
        link: AutopilotLink = AgentLink(config)
        return nullcontext(link)
    if backend == "mavsdk":
        from qmhil.link.mavsdk_backend import MavsdkLink, MavsdkLinkConfig

        return MavsdkLink(MavsdkLinkConfig.from_agent_config(config))
    raise ValueError(f"unknown autopilot backend {backend!r} (expected one of {', '.join(BACKENDS)})")
