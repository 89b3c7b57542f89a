"""Helpers for bus tests: free loopback ports and client sessions (multicast scouting is always off)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
from pathlib import Path

from qmhil.bus.session import Bus, BusConfig


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def client(endpoint: str, team: str = "t") -> Bus:
    return Bus(BusConfig(team, "client", (endpoint,), ()))


def project_env() -> dict[str, str]:
    """The environment for a child ``python -m qmhil.cli``: the project root on PYTHONPATH."""
    import qmhil

    root = str(Path(qmhil.__file__).resolve().parent.parent)
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def kill_group(proc: subprocess.Popen[bytes]) -> None:
    """Kill a child started with start_new_session=True and everything in its process group."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)
