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

from collections.abc import Mapping
from contextlib import AbstractContextManager, nullcontext
from typing import Any, Protocol

from numpy.typing import ArrayLike

from qmhil.link.mavlink_link import AgentLink, LinkState, ParamValue, Telemetry

__all__ = ["BACKENDS", "AutopilotLink", "link_stats", "open_autopilot_link"]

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

    @property
    def params(self) -> Mapping[str, ParamValue]:
        """Autopilot parameters read so far (:meth:`request_param`), by name."""
        ...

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

    def request_param(self, now_ns: int, name: str) -> None: ...


def open_autopilot_link(backend: str, link: AgentLink) -> AbstractContextManager[AutopilotLink]:
    """The link for ``backend`` (one of :data:`BACKENDS`) as a context manager that releases it.

    ``link`` is the agent's pymavlink link: used as is for ``pymavlink``; for ``mavsdk`` a
    :class:`~qmhil.link.mavsdk_backend.MavsdkLink` for the same vehicle, timing and telemetry rates
    (``link.config``) takes its place.
    """
    if backend == "pymavlink":
        chosen: AutopilotLink = link
        return nullcontext(chosen)
    if backend == "mavsdk":
        from qmhil.link.mavsdk_backend import MavsdkLink, MavsdkLinkConfig

        return MavsdkLink(MavsdkLinkConfig.from_agent_config(link.config))
    raise ValueError(f"unknown autopilot backend {backend!r} (expected one of {', '.join(BACKENDS)})")


def link_stats(link: AutopilotLink) -> dict[str, Any]:
    """Backend-specific counters for the process's stats line (the pymavlink link's: its codec errors)."""
    stats = getattr(link, "stats", None)
    if callable(stats):
        extra: dict[str, Any] = stats()
        return extra
    codec_stats = getattr(link, "codec_stats", None)
    if codec_stats is None:
        return {}
    return {"bad_packets": codec_stats.bad_total, "bad_packets_by_reason": dict(codec_stats.by_reason),
            "signed_ok": codec_stats.signed_ok}
