"""Helpers for SITL tests: free loopback ports, the orchestrator as a child process, cleanup by pid."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import qmhil
from qmhil.bench.sitl import loopback_sets

ROOT = Path(qmhil.__file__).resolve().parent.parent
TRANSPORT = ROOT / "configs" / "transport.toml"


def loopback_overrides(n_vehicles: int = 3) -> list[str]:
    """``--set`` values putting every endpoint of a run on free loopback ports."""
    return loopback_sets(n_vehicles)


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def start_sitl(out: Path, duration_s: float | None, sets: list[str], *extra: str,
               scenario: Path = TRANSPORT) -> subprocess.Popen[bytes]:
    """``qmhil sitl scenario`` (its own duration if ``duration_s`` is None) in a new session, pipes captured."""
    # --force: the provisional grasp-stability bound refuses transport (tests/check); SITL is tested here
    argv = [sys.executable, "-m", "qmhil.cli", "sitl", str(scenario), "--out", str(out), "--quiet", "--force", *extra]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    for s in sets:
        argv += ["--set", s]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            env=child_env(), start_new_session=True)


def child_pids(out: Path) -> dict[str, int]:
    path = out / "processes.json"
    if not path.exists():
        return {}
    try:
        return {name: int(v["pid"]) for name, v in json.loads(path.read_text()).items()}
    except (json.JSONDecodeError, KeyError):
        return {}


def running(pid: int) -> bool:
    """True if ``pid`` is a live (non-zombie) process that is one of ours."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError):
        return False
    state = stat.rsplit(")", 1)[1].split()[0]
    return state != "Z" and b"qmhil" in cmd


def kill_all(proc: subprocess.Popen[bytes], out: Path) -> None:
    """Kill the orchestrator's group and every child group it recorded (test cleanup)."""
    if proc.poll() is None:  # unreaped: its pid (= its group id) is still ours
        os.killpg(proc.pid, signal.SIGKILL)
    for pid in child_pids(out).values():
        if running(pid):  # a live qmhil process with the recorded pid: one the orchestrator left behind
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    try:
        proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pass


def wait_for(cond: Callable[[], bool], timeout_s: float = 120.0, poll_s: float = 0.1) -> bool:
    """Poll ``cond`` until true (a bounded wait for an event, not a deadline under test)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


def log_has(out: Path, name: str, text: str) -> bool:
    p = out / "logs" / f"{name}.err"
    return p.exists() and text in p.read_text(errors="replace")
