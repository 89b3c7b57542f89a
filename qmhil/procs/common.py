"""Shared plumbing of the process mains: signal handling, loop health, the stats line, bus config.

Every qmhil process stops cleanly on SIGINT or SIGTERM (:func:`stop_on_signals`), measures its loop
(:class:`LoopMeter`: tick count, ticks that ran a period or more late, achieved rates, compute time)
and prints one ``QMHIL_STATS {json}`` line on stdout when it exits, which ``qmhil sitl`` collects
into the run summary. An agent also times its inputs and outputs (:class:`AgentTimer`: supervisor →
agent setpoint latency, telemetry → setpoint latency, compute per tick, carried in its status) and
reads its autopilot's parameters back (:class:`ParamReadback`, published on ``vehicle/<i>/params``).
"""

from __future__ import annotations

import ctypes
import json
import os
import resource
import signal
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

import numpy as np

from qmhil.bus.messages import AgentTiming, AutopilotParams, LoopStats
from qmhil.bus.session import BusConfig, Mode
from qmhil.config import Scenario

__all__ = ["PARENT_ENV", "READBACK_PARAMS", "STATS_PREFIX", "AgentTimer", "LoopMeter", "ParamReadback",
           "StampedReceiver", "bus_config", "emit_stats", "follow_parent", "log", "mavlink_msgids", "stop_on_signals"]

READBACK_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DL_LOSS_T", "NAV_DLL_ACT", "COM_RC_IN_MODE",
                   "COM_DISARM_LAND", "MPC_THR_HOVER", "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P",
                   "MC_PITCHRATE_P", "MC_YAWRATE_P")
"""Autopilot parameters an agent reads back at start (failsafe behaviour and the attitude loop's gains)."""
_ATTITUDE_QUATERNION = 31
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux's SO_TIMESTAMPNS (the control message, SCM_TIMESTAMPNS, has the same value); Python 3.11 does not name it."""
_TIMESPEC = struct.Struct("@qq")
"""struct timespec on 64-bit Linux: seconds, nanoseconds."""

STATS_PREFIX = "QMHIL_STATS "
PARENT_ENV = "QMHIL_SITL_PARENT_PID"
"""Set by ``qmhil sitl`` in its children's environment: the orchestrator's pid (see :func:`follow_parent`)."""
_PR_SET_PDEATHSIG = 1
_ORPHAN_GRACE_S = 12


@contextmanager
def stop_on_signals(restore: bool = False) -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs.

    A process main ignores further stop signals after the block (``restore=False``): one that arrives while
    the process is already winding down (closing files, printing its stats line, interpreter shutdown, where
    CPython resets Python-level handlers to the default) must not turn into a death by signal; SIGKILL still
    ends a hung wind-down. ``restore=True`` puts the previous handlers back."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    if not follow_parent():
        stop.set()  # started by an orchestrator that is already gone
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h if restore else signal.SIG_IGN)


def follow_parent() -> bool:
    """A child of ``qmhil sitl`` asks the kernel for SIGTERM when the orchestrator dies, however it dies
    (SIGKILL included: its own clean-up cannot run then), so no child outlives it. Linux only; elsewhere, and
    for a process not started by ``qmhil sitl``, nothing happens. False if the orchestrator is already gone."""
    want = os.environ.get(PARENT_ENV)
    if not want or not sys.platform.startswith("linux"):
        return True
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return True
    if str(os.getppid()) != want:  # checked after the request: no window where the death goes unseen
        return False
    threading.Thread(target=_watch_parent, args=(want,), name="qmhil-parent-watch", daemon=True).start()
    return True


def _watch_parent(want: str) -> None:
    """Belt and braces for :func:`follow_parent`: once the orchestrator is gone, ask this process to stop
    (SIGTERM) and, if it is still here :data:`_ORPHAN_GRACE_S` later (a main thread stuck in a native call
    never runs its Python signal handler), end it."""
    while str(os.getppid()) == want:
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(_ORPHAN_GRACE_S)
    os._exit(0)


def bus_config(sc: Scenario, mode: Mode | None = None, endpoint: str | None = None, *, role: str | None = None,
               index: int = 0) -> BusConfig:
    """Process ``role``'s session (its credentials with ``security.zenoh_auth``)."""
    return BusConfig.from_scenario(sc, mode=mode, endpoint=endpoint, role=role, index=index)


def emit_stats(role: str, index: int, stats: dict[str, Any]) -> None:
    """Print the process's final stats line (stdout, one line of JSON after :data:`STATS_PREFIX`)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu = {"cpu_user_s": usage.ru_utime, "cpu_sys_s": usage.ru_stime, "max_rss_mb": usage.ru_maxrss / 1024}
    line = json.dumps({"role": role, "index": index, **stats, **cpu}, separators=(",", ":"), default=_jsonable)
    print(STATS_PREFIX + line, flush=True)


def log(role: str, text: str) -> None:
    print(f"[{role}] {text}", file=sys.stderr, flush=True)


class LoopMeter:
    """Health of a loop driven by the shared (simulated) clock.

    :meth:`tick` is called once per executed tick with the tick's due time and the newest time of the
    shared clock the process has seen; a tick run when the clock is already a full period past its due
    time is *late* (the loop fell behind and skipped ahead).
    """

    def __init__(self, period_ns: int, window: int = 4000, percentile_every: int = 50) -> None:
        self.period_ns = int(period_ns)
        self._pct_every = max(1, int(percentile_every))
        self._pct: tuple[int, float, float] | None = None  # (ticks when computed, p50, p99)
        self.ticks = 0
        self.late = 0
        self._first_wall_ns: int | None = None
        self._last_wall_ns = 0
        self._first_sim_ns: int | None = None
        self._last_sim_ns = 0
        self._compute_ns: deque[int] = deque(maxlen=window)

    def tick(self, due_ns: int, now_sim_ns: int, compute_ns: int) -> None:
        wall = time.monotonic_ns()
        if self._first_wall_ns is None:
            self._first_wall_ns = wall
            self._first_sim_ns = now_sim_ns
        self._last_wall_ns = wall
        self._last_sim_ns = now_sim_ns
        self.ticks += 1
        if now_sim_ns - due_ns >= self.period_ns:
            self.late += 1
        self._compute_ns.append(int(compute_ns))

    def stats(self) -> LoopStats:
        if self._first_wall_ns is None or self.ticks < 2:
            return LoopStats(ticks=self.ticks, late=self.late)
        wall_s = (self._last_wall_ns - self._first_wall_ns) * 1e-9
        sim_s = (self._last_sim_ns - (self._first_sim_ns or 0)) * 1e-9
        if self._pct is None or self.ticks - self._pct[0] >= self._pct_every:  # a percentile per tick costs
            c = np.asarray(self._compute_ns, dtype=float) * 1e-3  # more than some loops' own work
            p50, p99 = np.percentile(c, (50, 99))
            self._pct = (self.ticks, float(p50), float(p99))
        return LoopStats(
            ticks=self.ticks, late=self.late,
            rate_hz_wall=(self.ticks - 1) / wall_s if wall_s > 0 else 0.0,
            rate_hz_sim=(self.ticks - 1) / sim_s if sim_s > 0 else 0.0,
            compute_us_p50=self._pct[1], compute_us_p99=self._pct[2],
        )  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        self._pct = None  # exact at the end
        s = self.stats()
        return {f: getattr(s, f) for f in s.__struct_fields__} | {
            "late_share": (s.late / s.ticks) if s.ticks else 0.0,
            "period_ms": self.period_ns * 1e-6,
        }


class AgentTimer:
    """An agent's timing events between two statuses, as :class:`~qmhil.bus.messages.AgentTiming`.

    :meth:`on_setpoint` runs in the Zenoh callback thread (supervisor publish → receipt, wall clock of
    the two processes); :meth:`on_datagram` for every MAVLink datagram from the autopilot and
    :meth:`on_setpoint_sent` after each SET_ATTITUDE_TARGET leaves (receipt of the newest attitude
    telemetry → the first setpoint sent after it, this process's monotonic clock); :meth:`take` empties it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sp: list[float] = []
        self._tel: list[float] = []
        self._compute: list[float] = []
        self._att_rx_ns: int | None = None

    def on_setpoint(self, msg: Any) -> None:
        pub = getattr(msg, "pub_wall_ns", None)
        if pub is not None:
            lat = (time.time_ns() - pub) * 1e-3
            with self._lock:
                self._sp.append(lat)

    def on_datagram(self, data: bytes, rx_wall_ns: int | None = None) -> None:
        """``rx_wall_ns``: when the datagram arrived (``time.time_ns`` clock, e.g. the kernel's stamp from
        :class:`StampedReceiver`); None: now."""
        if _ATTITUDE_QUATERNION in mavlink_msgids(data):
            now = time.monotonic_ns()
            self._att_rx_ns = now if rx_wall_ns is None else now - max(0, time.time_ns() - rx_wall_ns)

    def on_setpoint_sent(self) -> None:
        if self._att_rx_ns is not None:
            self._tel.append((time.monotonic_ns() - self._att_rx_ns) * 1e-3)
            self._att_rx_ns = None

    def on_tick(self, compute_ns: int) -> None:
        self._compute.append(compute_ns * 1e-3)

    def take(self) -> AgentTiming:
        with self._lock:
            sp, self._sp = self._sp, []
        tel, self._tel = self._tel, []
        comp, self._compute = self._compute, []
        return AgentTiming(setpoint_latency_us=tuple(sp), telemetry_to_setpoint_us=tuple(tel),
                           compute_us=tuple(comp))


class StampedReceiver:
    """Datagrams of a non-blocking UDP socket with their arrival time: :meth:`recv` gives ``(data, rx_wall_ns)``,
    the kernel's receive stamp (``time.time_ns`` clock; Linux ``SO_TIMESTAMPNS``), so a datagram read a while
    after it arrived still dates from its arrival. Elsewhere ``rx_wall_ns`` is None (read time).

    Raises what ``recvfrom`` raises (``BlockingIOError`` when nothing is waiting)."""

    def __init__(self, sock: socket.socket, bufsize: int = 65535) -> None:
        self._sock = sock
        self._bufsize = bufsize
        self._stamped = False
        if sys.platform.startswith("linux"):
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self._ancbufsize = socket.CMSG_SPACE(_TIMESPEC.size) if self._stamped else 0

    def recv(self) -> tuple[bytes, int | None]:
        if not self._stamped:
            return self._sock.recv(self._bufsize), None
        data, anc, _flags, _addr = self._sock.recvmsg(self._bufsize, self._ancbufsize)
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(value)
                return data, sec * 1_000_000_000 + nsec
        return data, None


class ParamReadback:
    """Reads ``names`` from the autopilot with the MAVLink parameter protocol (PARAM_REQUEST_READ, retried
    for the missing ones every ``retry_s`` of the shared clock) and yields an
    :class:`~qmhil.bus.messages.AutopilotParams` once all have answered (or ``give_up_s`` has passed, with
    the rest listed as missing), then again every ``republish_s`` (for a late recorder).

    ``link`` is duck-typed: ``request_param(now_ns, name)`` and ``params`` (name → object with ``value``).
    """

    def __init__(self, vehicle: int, names: tuple[str, ...] = READBACK_PARAMS, *, retry_s: float = 0.5,
                 give_up_s: float = 5.0, republish_s: float = 2.0) -> None:
        self.vehicle = vehicle
        self.names = names
        self._retry_ns, self._give_up_ns, self._republish_ns = (int(x * 1e9) for x in (retry_s, give_up_s,
                                                                                        republish_s))
        self._first_ns: int | None = None
        self._last_req_ns: int | None = None
        self._last_pub_ns: int | None = None
        self._done = False

    def tick(self, link: Any, now_ns: int) -> AutopilotParams | None:
        if self._done and self._last_pub_ns is not None and now_ns - self._last_pub_ns < self._republish_ns:
            return None  # the common case, every tick once all have answered
        got = {n: float(link.params[n].value) for n in self.names if n in link.params}
        missing = tuple(n for n in self.names if n not in got)
        self._done = not missing
        if self._first_ns is None:
            self._first_ns = now_ns
        if missing and (self._last_req_ns is None or now_ns - self._last_req_ns >= self._retry_ns):
            for n in missing:
                link.request_param(now_ns, n)
            self._last_req_ns = now_ns
        if missing and now_ns - self._first_ns < self._give_up_ns:
            return None
        if self._last_pub_ns is not None and now_ns - self._last_pub_ns < self._republish_ns:
            return None
        self._last_pub_ns = now_ns
        return AutopilotParams(t_ns=now_ns, vehicle=self.vehicle, params=got, missing=missing)


def mavlink_msgids(data: bytes) -> list[int]:
    """Message ids of the MAVLink 1/2 frames in one datagram (header walk only, no CRC check)."""
    ids: list[int] = []
    i, n = 0, len(data)
    while i + 8 <= n:
        magic = data[i]
        if magic == 0xFD:
            if i + 12 > n:
                break
            ids.append(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif magic == 0xFE:
            ids.append(data[i + 5])
            i += 8 + data[i + 1]
        else:
            break
    return ids


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
