"""``qmhil bench sitl``: latency and loop rates of a short SITL run, beside references measured in the same run.

Runs ``qmhil sitl`` (default ``configs/transport.toml``, 3 s of scenario time) on free loopback ports and
reports, from its ``summary.json`` (itself computed from the recording):

* supervisor → agent setpoint latency over Zenoh (publish → the agent's callback, every setpoint), beside
  a bare Zenoh put → callback between two sessions of the same bus config as the team's (peers that found
  each other through the run's router, as ``qmhil sitl`` runs its children) and QoS (express, REAL_TIME,
  DROP), measured by this process while the team runs;
* telemetry → setpoint latency in the agents (ATTITUDE_QUATERNION datagram received → the
  SET_ATTITUDE_TARGET sent after it; it includes waiting for the plant's next tick cue), beside the
  agents' compute time per tick;
* per-process loop rates (per second of the shared clock and of wall time) and late-tick shares.

Medians and p99s, µs. The machine's load is printed with them: these are wall-clock numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.config import load_scenario

__all__ = ["main", "run", "zenoh_put_get_us"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
_BENCH_KEY = "qmhil_bench"  # outside qmhil/<team>/**: the recorder does not see the reference traffic


def run(config: Path, duration_s: float = 3.0, speed: float = 1.0, out: Path | None = None,
        pings: int = 500, node_lag: int = 0) -> dict[str, Any]:
    """One SITL run (``--node-lag node_lag``) and the reference measured during it; the numbers :func:`main`
    prints."""
    sc = load_scenario(config)
    n = len(sc.vehicles)
    out_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="qmhil-bench-sitl-"))
    sets = loopback_sets(n)
    endpoint = sets[0].split("=", 1)[1]
    argv = [sys.executable, "-m", "qmhil.cli", "sitl", str(config), "--out", str(out_dir), "--duration",
            repr(duration_s), "--speed", repr(speed), "--node-lag", str(int(node_lag)), "--quiet"]
    for s in sets:
        argv += ["--set", s]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)  # fmt: skip
    reference: dict[str, Any] = {"p50": None, "p99": None, "n": 0, "lost": 0}
    try:
        plant_err = out_dir / "logs" / "plant.err"
        while proc.poll() is None and not (plant_err.exists() and "releasing the team" in plant_err.read_text()):
            time.sleep(0.1)
        if proc.poll() is None:
            reference = zenoh_put_get_us(sc, endpoint, pings)
        _, err = proc.communicate(timeout=600 + 60 * duration_s / speed)
    except BaseException:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)  # the orchestrator stops its children by pid
            proc.wait(timeout=60)
        raise
    summary_path = out_dir / "summary.json"
    if proc.returncode != 0 or not summary_path.exists():
        raise RuntimeError(f"qmhil sitl exited with code {proc.returncode}: "
                           f"{err.decode(errors='replace').strip().splitlines()[-1:]}")
    s = json.loads(summary_path.read_text())
    return {"scenario": sc.name, "vehicles": n, "duration_s": s.get("duration_s"), "speed": speed,
            "node_lag": s["sitl"].get("node_lag", 0),
            "realtime_factor": s.get("realtime_factor"), "latency_us": s.get("latency_us"),
            "zenoh_put_get_us": reference, "loops": s.get("loops"),
            "hil_round_trip_us": s["sitl"]["latency_us"].get("plant_autopilots_hil"), "out": str(out_dir),
            "loadavg": os.getloadavg()}  # fmt: skip


def zenoh_put_get_us(sc: Any, endpoint: str, pings: int, period_s: float = 0.005) -> dict[str, Any]:
    """One-way latency of a bare Zenoh put → subscriber callback between two sessions of ``sc``'s bus config
    (peers found through the router at ``endpoint``; with ``security.zenoh_auth``, clients of it, as the team's
    children then are), with the control topics' QoS; p50/p99 µs over ``pings`` puts."""
    from qmhil.bus.session import Bus, BusConfig, qos_for

    auth = sc.security.zenoh_auth  # then the team's clients go through the router: so does the reference
    cfg = BusConfig.from_scenario(sc, mode="client" if auth else "peer", endpoint=endpoint, role="monitor")
    q = qos_for("vehicle/setpoint")
    got: list[float] = []
    arrived = threading.Event()

    def on_sample(sample: Any) -> None:
        got.append((time.perf_counter_ns() - int(sample.payload.to_bytes())) * 1e-3)
        arrived.set()

    with Bus(cfg) as a, Bus(cfg) as b:
        key = f"{_BENCH_KEY}/{os.getpid()}/ping"
        sub = b.session.declare_subscriber(key, on_sample)
        pub = a.session.declare_publisher(key, congestion_control=q.congestion_control, priority=q.priority,
                                          express=q.express)  # fmt: skip
        time.sleep(1.0)  # let the peers link and the subscription reach the publisher
        lost = 0
        for _ in range(pings):
            arrived.clear()
            pub.put(str(time.perf_counter_ns()).encode())
            if not arrived.wait(1.0):
                lost += 1
            time.sleep(period_s)
        pub.undeclare()
        sub.undeclare()
    x = np.asarray(got, dtype=float)
    return {"p50": float(np.percentile(x, 50)) if x.size else None,
            "p99": float(np.percentile(x, 99)) if x.size else None, "n": int(x.size), "lost": lost}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="qmhil bench sitl")
    ap.add_argument("--config", type=Path, default=CONFIGS / "transport.toml")
    ap.add_argument("--duration", type=float, default=3.0, help="scenario seconds (default 3)")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--out", type=Path, help="run directory (default: a temporary one)")
    ap.add_argument("--pings", type=int, default=500, help="reference Zenoh puts (default 500)")
    ap.add_argument("--node-lag", type=int, default=0, choices=range(0, 10), metavar="N",
                    help="qmhil sitl's --node-lag (default 0: strict node lockstep)")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON")
    a = ap.parse_args(argv)
    try:
        r = run(a.config, a.duration, a.speed, a.out, a.pings, a.node_lag)
    except (RuntimeError, OSError) as e:
        print(f"qmhil bench sitl: {e}", file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps(r, indent=2))
        return 0
    _print(r)
    return 0


def _print(r: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    lat, ref = r["latency_us"] or {}, r["zenoh_put_get_us"]
    load = ", ".join(f"{x:.1f}" for x in r["loadavg"])
    t = Table(title=f"SITL latency, {r['scenario']} ({r['vehicles']} vehicles, {r['duration_s']} s at speed "
                    f"{r['speed']:g}, node lag {r['node_lag']}; real-time factor {r['realtime_factor']}; "
                    f"load average {load}), µs")
    for col in ("path", "p50", "p99", "n", "reference (same run)", "ref p50", "ref p99", "ref n"):
        t.add_column(col, justify="left" if col in ("path", "reference (same run)") else "right")

    def row(name: str, m: dict[str, Any] | None, ref_name: str, rm: dict[str, Any] | None) -> None:
        m, rm = m or {}, rm or {}
        t.add_row(name, _f(m.get("p50")), _f(m.get("p99")), str(m.get("n", "")), ref_name, _f(rm.get("p50")),
                  _f(rm.get("p99")), str(rm.get("n", "")))

    row("supervisor → agent setpoint (Zenoh)", lat.get("supervisor_to_agent"), "bare Zenoh put → callback", ref)
    row("agent telemetry → setpoint (MAVLink)", lat.get("telemetry_to_setpoint"), "agent compute per tick",
        lat.get("agent_compute"))
    row("plant ↔ autopilots HIL lockstep", r.get("hil_round_trip_us"), "", None)
    c = Console(width=max(Console().width, 130))
    c.print(t)
    lt = Table(title="loop rates (scenario window; late = a full period or more behind)")
    for col in ("process", "Hz (shared clock)", "Hz (wall)", "late share"):
        lt.add_column(col, justify="left" if col == "process" else "right")
    for name, lp in (r["loops"] or {}).items():
        lp = lp or {}
        share = lp.get("late_share")
        lt.add_row(name, _f(lp.get("rate_hz_sim"), 1), _f(lp.get("rate_hz_wall"), 1),
                   "—" if share is None else f"{share:.1%}")
    c.print(lt)
    if ref.get("lost"):
        c.print(f"reference: {ref['lost']} of {ref['n'] + ref['lost']} puts not received within 1 s")


def _f(v: Any, digits: int = 0) -> str:
    return "—" if v is None else f"{v:,.{digits}f}"


def loopback_sets(n: int) -> list[str]:
    """``--set`` values putting every endpoint of an ``n``-vehicle run on free loopback ports (router,
    simulator, MAVLink); also what the SITL tests use."""
    tcp = _free_base(n + 1, socket.SOCK_STREAM)
    udp = _free_base(2 * n, socket.SOCK_DGRAM)
    return [f"network.zenoh_router_endpoint=tcp/127.0.0.1:{tcp}", f"network.simulator_port_base={tcp + 1}",
            f"network.mavlink_agent_port_base={udp}", f"network.mavlink_autopilot_port_base={udp + n}"]


def _free_base(n: int, kind: int) -> int:
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 60000 - n)
        if all(_free(base + k, kind) for k in range(n)):
            return base
    raise RuntimeError("no free loopback port range found")


def _free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True
