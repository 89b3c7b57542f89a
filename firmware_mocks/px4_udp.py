"""Run a :class:`~firmware_mocks.px4.Px4Mock` behind a real UDP socket (loopback tests, `qmhil sitl`).

One thread, one socket, a ``select`` loop: datagrams are fed to the mock as they arrive (one at a
time), the mock is ticked at ``tick_hz`` on ``time.monotonic_ns()`` since start, and its output for
``endpoint`` is sent to ``remote`` if given (PX4's ``-o`` partner port, e.g. 14540+i) or else to
every peer that has sent us something (``udpin``-style). Use it as a context manager; ``stop()``
joins the thread and closes the socket. The mock belongs to the runner's thread while it runs:
read its state after ``stop()`` or through :meth:`Px4UdpRunner.call`.
"""

from __future__ import annotations

import queue
import select
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, TypeVar

import numpy as np

from firmware_mocks.px4 import Px4Mock, VehicleEstimate, VehicleStateLike

__all__ = ["Px4UdpRunner", "resting_state"]

T = TypeVar("T")


def resting_state(t_ns: int) -> VehicleEstimate:
    """A vehicle sitting level at the origin (no plant attached)."""
    return VehicleEstimate(t_ns, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3))


class Px4UdpRunner:
    def __init__(
        self,
        mock: Px4Mock,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        remote: tuple[str, int] | None = None,
        *,
        endpoint: str = "api",
        tick_hz: float = 250.0,
        state_fn: Callable[[int], VehicleStateLike | None] | None = resting_state,
    ) -> None:
        self.mock = mock
        self.endpoint = endpoint
        self.remote = remote
        self._bind = bind
        self._period_ns = int(1e9 / tick_hz)
        self._state_fn = state_fn
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._calls: queue.Queue[tuple[Callable[[Px4Mock], Any], queue.Queue[Any]]] = queue.Queue()
        self.peers: set[tuple[str, int]] = set()
        self.datagrams_in = 0
        self.datagrams_out = 0
        self.error: BaseException | None = None

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("runner not started")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def start(self) -> Px4UdpRunner:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self._bind)
        sock.setblocking(False)
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="px4-mock-udp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Px4UdpRunner:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def call(self, fn: Callable[[Px4Mock], T], timeout_s: float = 2.0) -> T:
        """Run ``fn(mock)`` on the runner's thread and return its result."""
        reply: queue.Queue[Any] = queue.Queue(maxsize=1)
        self._calls.put((fn, reply))
        return reply.get(timeout=timeout_s)  # type: ignore[no-any-return]

    def _run(self) -> None:
        assert self._sock is not None
        sock = self._sock
        t0 = time.monotonic_ns()
        next_tick = t0
        try:
            while not self._stop.is_set():
                now = time.monotonic_ns()
                timeout = max(0.0, (next_tick - now) / 1e9)
                readable, _, _ = select.select([sock], [], [], min(timeout, 0.05))
                if readable:
                    for _ in range(64):
                        try:
                            data, addr = sock.recvfrom(65535)
                        except BlockingIOError:
                            break
                        self.peers.add((str(addr[0]), int(addr[1])))
                        self.datagrams_in += 1
                        self.mock.receive(data, time.monotonic_ns() - t0, self.endpoint)
                now = time.monotonic_ns()
                if now >= next_tick:
                    t = now - t0
                    self.mock.tick(t, self._state_fn(t) if self._state_fn is not None else None)
                    next_tick += self._period_ns
                    if next_tick < now:
                        next_tick = now + self._period_ns
                while not self._calls.empty():
                    fn, reply = self._calls.get_nowait()
                    reply.put(fn(self.mock))
                self._flush(sock)
        except BaseException as err:  # surfaced to the owner; the thread must not die silently
            self.error = err

    def _flush(self, sock: socket.socket) -> None:
        out = self.mock.outbox()
        dests = [self.remote] if self.remote is not None else sorted(self.peers)
        for ep, data in out:
            if ep != self.endpoint:
                continue
            for dest in dests:
                try:
                    sock.sendto(data, dest)
                    self.datagrams_out += 1
                except OSError:
                    pass  # e.g. ICMP port unreachable from a peer that went away
