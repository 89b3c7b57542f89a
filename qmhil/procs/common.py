"""Shared plumbing of the process mains: signal handling, loop health, the stats line, bus config.

Every qmhil process stops cleanly on SIGINT or SIGTERM (:func:`stop_on_signals`), measures its loop
(:class:`LoopMeter`: tick count, ticks that ran a period or more late, achieved rates, compute time)
and prints one ``QMHIL_STATS {json}`` line on stdout when it exits, which ``qmhil sitl`` collects
into the run summary.
"""

from __future__ import annotations

import json
import resource
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

import numpy as np

from qmhil.bus.messages import LoopStats
from qmhil.bus.session import BusConfig, Mode
from qmhil.config import Scenario

__all__ = ["STATS_PREFIX", "LoopMeter", "bus_config", "emit_stats", "log", "stop_on_signals"]

STATS_PREFIX = "QMHIL_STATS "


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
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h if restore else signal.SIG_IGN)


def bus_config(sc: Scenario, mode: Mode | None = None, endpoint: str | None = None) -> BusConfig:
    return BusConfig.from_scenario(sc, mode=mode, endpoint=endpoint)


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

    def __init__(self, period_ns: int, window: int = 4000) -> None:
        self.period_ns = int(period_ns)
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
        c = np.asarray(self._compute_ns, dtype=float) * 1e-3
        return LoopStats(
            ticks=self.ticks, late=self.late,
            rate_hz_wall=(self.ticks - 1) / wall_s if wall_s > 0 else 0.0,
            rate_hz_sim=(self.ticks - 1) / sim_s if sim_s > 0 else 0.0,
            compute_us_p50=float(np.percentile(c, 50)), compute_us_p99=float(np.percentile(c, 99)),
        )  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        s = self.stats()
        return {f: getattr(s, f) for f in s.__struct_fields__} | {
            "late_share": (s.late / s.ticks) if s.ticks else 0.0,
            "period_ms": self.period_ns * 1e-6,
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
