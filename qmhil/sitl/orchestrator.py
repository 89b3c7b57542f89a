"""``qmhil sitl SCENARIO``: the whole team as separate OS processes on loopback, with a live display.

Starts, each in its own session/process group (stdout/stderr to ``DIR/logs/<name>.{out,err}``, pids in
``DIR/processes.json`` as they start):
the Zenoh router, the recorder (``DIR/run.mcap``), the plant, one PX4 mock autopilot and one agent per
vehicle, and the supervisor — ``3 + 2N`` processes. It follows the run on the bus (liveliness, object
state, agent status, ground truth) and ends it when the scenario time reaches the duration, on Ctrl-C
(SIGINT) or SIGTERM, or when a child dies. Children are stopped by pid in dependency order (plant,
supervisor, agents, autopilots, recorder, router): SIGINT, then SIGTERM, then SIGKILL, each after a grace
period. The plant goes first, so the simulated world stops where the run ended: a plant still stepping
while its nodes stop would fly the team on without them (unpowered arms, held setpoints) into the
recording's tail. Then ``DIR/summary.json`` (the ``qmhil run`` fields computed from the recording, plus a
``sitl`` section with every process's exit code and loop statistics) is written, and printed without the
per-process stats.

Security (``[security]``, docs/security.md): with signing or Zenoh authentication on (the default), the
team's keys are made on first use (``qmhil keys init`` into ``security.keys_dir``, kept afterwards); every
agent and mock autopilot loads its vehicle's signing key, the router its authentication and access-control
config, every other child its role's credentials, and this process's display the ``monitor``'s.

Zenoh: with ``security.zenoh_auth`` the children are *clients* of the router, which authenticates every
session and enforces the access control: every message goes through it. Without authentication they run
as *peers* (``network.zenoh_mode = "peer"``, listening on loopback): they find each other through the
router and then exchange data on direct links, one hop instead of two for every message (the lockstep
round trips are the run's critical path) — but a peer's direct links bypass the router's checks, which is
why authentication rules peers out. ``--set network.zenoh_mode=client`` keeps every child a client
without authentication too (the multi-host layout).

Exit code: 0 when the run completed and every child exited 0; 1 when a child died early (its name,
exit code and last stderr lines are printed) or the team never got going; 130 after Ctrl-C.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

import numpy as np
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

import qmhil
from qmhil.bus import messages as bm
from qmhil.bus.session import Bus, BusConfig
from qmhil.config import ConfigError, Scenario
from qmhil.procs.common import PARENT_ENV, STATS_PREFIX
from qmhil.security.setup import ensure_keys
from qmhil.sitl.summary import read_recording, summarize

__all__ = ["PACE_TOLERANCE", "Child", "RunOutcome", "child_commands", "main", "pace_verdict"]

STOP_ORDER = ("plant", "supervisor", "agent", "px4-mock", "recorder", "router")
_CAUSE_ORDER = ("router", "plant", "recorder", "supervisor", "agent", "px4-mock")
"""When several children die together, the first failed one in this order is named as the cause."""
_GRACE_S = (5.0, 3.0)  # after SIGINT, after SIGTERM (then SIGKILL)


@dataclass
class Child:
    name: str
    role: str
    argv: list[str]
    popen: subprocess.Popen[bytes] | None = None
    out_path: Path | None = None
    err_path: Path | None = None
    exit_code: int | None = None
    stopped_by_us: bool = False
    signals_sent: list[str] = field(default_factory=list)
    _files: list[IO[bytes]] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen is not None else None

    def poll(self) -> int | None:
        if self.popen is None:
            return None
        if self.exit_code is None:
            self.exit_code = self.popen.poll()
        return self.exit_code

    def stderr_tail(self, n: int = 15) -> str:
        if self.err_path is None or not self.err_path.exists():
            return ""
        lines = self.err_path.read_text(errors="replace").splitlines()
        return "\n".join(lines[-n:])

    def stats(self) -> dict[str, Any] | None:
        if self.out_path is None or not self.out_path.exists():
            return None
        for line in reversed(self.out_path.read_text(errors="replace").splitlines()):
            if line.startswith(STATS_PREFIX):
                try:
                    parsed: dict[str, Any] = json.loads(line[len(STATS_PREFIX):])
                    return parsed
                except json.JSONDecodeError:
                    return None
        return None


@dataclass
class RunOutcome:
    ended: str  # "completed", "interrupted", "failed"
    reason: str
    failed_child: Child | None = None
    t_release_wall: float | None = None


def child_commands(sc: Scenario, scenario_path: str, set_args: list[str], out_dir: Path, speed: float,
                   python: str = sys.executable, node_lockstep: bool = True, node_lag: int = 0,
                   duration_s: float | None = None, autopilot_backend: str = "pymavlink") -> list[Child]:
    """The processes of a SITL run, in start order."""
    base = [python, "-m", "qmhil.cli"]
    if not sc.security.zenoh_auth and not any(s.startswith("network.zenoh_mode=") for s in set_args):
        set_args = [*set_args, "network.zenoh_mode=peer"]  # one host: direct peer links (module docstring)
    sets = [a for s in set_args for a in ("--set", s)]
    n = len(sc.vehicles)
    kids = [
        Child("router", "router", base + ["router", scenario_path, *sets]),
        Child("recorder", "recorder", base + ["record", scenario_path, *sets, "--out", str(out_dir / "run.mcap")]
              + ([] if duration_s is None else ["--duration", repr(float(duration_s))])),
        Child("plant", "plant", base + ["plant", scenario_path, *sets, "--speed", repr(speed)]
              + ([] if node_lockstep else ["--no-node-lockstep"]) + ([f"--node-lag={node_lag}"] if node_lag else [])),
    ]
    kids += [Child(f"px4-mock-{i}", "px4-mock",
                   [python, "-m", "qmhil.sitl.px4_sitl", scenario_path, "--instance", str(i), *sets])
             for i in range(n)]  # fmt: skip
    kids += [Child(f"agent-{i}", "agent", base + ["agent", scenario_path, *sets, "--vehicle", str(i),
                                                  "--autopilot-backend", autopilot_backend])
             for i in range(n)]  # fmt: skip
    kids.append(Child("supervisor", "supervisor", base + ["supervisor", scenario_path, *sets]))
    return kids


def main(scenario: Scenario, *, set_args: list[str] | None = None, out: str | Path | None = None,
         duration_s: float | None = None, speed: float = 1.0, quiet: bool = False,
         startup_timeout_s: float = 120.0, run_timeout_s: float | None = None, node_lockstep: bool = True,
         node_lag: int = 0, autopilot_backend: str = "pymavlink") -> int:
    """Run ``scenario`` (loaded from ``scenario.source`` with ``set_args`` overrides) as processes."""
    sc = scenario
    if not sc.source:
        raise ValueError("the scenario must come from a file (its children load it again)")
    if not speed > 0:
        raise ValueError("speed must be positive")
    if autopilot_backend == "mavsdk" and sc.security.signing:
        raise ConfigError("--autopilot-backend mavsdk: MAVSDK's offboard link cannot sign MAVLink here; set "
                          "security.signing = false (--set security.signing=false) to fly it unsigned")
    duration = sc.duration_s if duration_s is None else float(duration_s)
    made = ensure_keys(sc)
    if made is not None and made.created and not quiet:
        print(f"qmhil sitl: made the team's keys in {made.path} ({len(made.created)} new secrets; "
              "kept for the next runs)", file=sys.stderr)
    out_dir = Path(out or f"runs/{sc.name}-sitl")
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)
    mcap = out_dir / "run.mcap"
    for stale in (mcap, out_dir / "processes.json", out_dir / "summary.json"):
        stale.unlink(missing_ok=True)
    err = Console(stderr=True)
    kids = child_commands(sc, sc.source, list(set_args or []), out_dir, speed, node_lockstep=node_lockstep,
                          node_lag=node_lag, duration_s=duration, autopilot_backend=autopilot_backend)
    timeout = run_timeout_s if run_timeout_s is not None else 60.0 + 30.0 * duration / speed
    wall0 = time.monotonic()
    with _interrupt_flag() as interrupted, ThreadPoolExecutor(1, thread_name_prefix="trim") as pool:
        # the mocks' trimmed-hover integrators, once for all while the router and recorder start (each mock
        # would otherwise build the team's plant and allocator itself: ≈ 1.5 s of CPU apiece at start-up)
        trims = pool.submit(_bench_trims, sc)
        try:
            outcome = _run(sc, kids, out_dir, duration, startup_timeout_s, timeout, interrupted, err, quiet, trims)
        finally:
            _stop_all(kids)
    wall = time.monotonic() - wall0
    summary = _summary(sc, kids, out_dir, duration, speed, outcome, wall)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:  # every process's own stats stay in the file: ~500 lines of a terminal otherwise
        shown = {**summary, "sitl": {k: v for k, v in summary["sitl"].items() if k != "processes"}}
        print(json.dumps(shown, indent=2))
        print(f"qmhil sitl: summary with every process's stats in {out_dir / 'summary.json'}, recording {mcap}")
    pace = summary["sitl"]["pace"]
    if outcome.ended == "completed" and not pace["kept"] and pace["achieved_speed"] is not None:
        print(f"qmhil sitl: the run went at {pace['achieved_speed']:.2f}× real time, not the requested {speed:g}× "
              "(the plant waits for its autopilots and nodes: this machine could not keep up; sitl.loops has each "
              "process's rate and late share)", file=sys.stderr)
    if outcome.ended == "failed":
        c = outcome.failed_child
        msg = f"qmhil sitl: {outcome.reason}"
        if c is not None:
            msg += f"\n--- last stderr lines of {c.name} ({c.err_path}):\n{c.stderr_tail()}"
        print(msg, file=sys.stderr)
        return 1
    if outcome.ended == "interrupted":
        print(f"qmhil sitl: interrupted; stopped {len(kids)} processes, recording {mcap}", file=sys.stderr)
        return 130
    unclean = [c for c in kids if c.exit_code != 0]
    if unclean:
        print("qmhil sitl: processes did not exit cleanly: "
              + ", ".join(f"{c.name} (code {c.exit_code})" for c in unclean), file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------------------------- running
def _bench_trims(sc: Scenario) -> list[tuple[float, float, float]]:
    from qmhil.sitl.px4_sitl import bench_trims

    return bench_trims(sc)


def _hand_trims(kids: list[Child], trims: Future[list[tuple[float, float, float]]], timeout_s: float) -> None:
    """Give every mock still to start its ``--bench-trim`` (a mock without one computes it itself: also when
    computing them here failed, so that its own log says why)."""
    try:
        values = trims.result(timeout=timeout_s)
    except Exception:  # noqa: BLE001 - the mocks then compute (and report) it themselves
        return
    for c in kids:
        if c.role == "px4-mock" and c.popen is None:
            trim = values[int(c.argv[c.argv.index("--instance") + 1])]
            # one argument with "=": a value starting with "-" would read as an option
            c.argv.append("--bench-trim=" + ",".join(repr(float(x)) for x in trim))


def _run(sc: Scenario, kids: list[Child], out_dir: Path, duration: float, startup_timeout_s: float,
         run_timeout_s: float, interrupted: list[bool], err: Console, quiet: bool,
         trims: Future[list[tuple[float, float, float]]] | None = None) -> RunOutcome:
    env = _child_env()
    by_name = {c.name: c for c in kids}
    host, port = _tcp_endpoint(sc.network.zenoh_router_endpoint)
    _start(by_name["router"], out_dir, env)
    deadline = time.monotonic() + startup_timeout_s
    while not _port_open(host, port):
        if (o := _check(kids, interrupted)) is not None:
            return o
        if time.monotonic() > deadline:
            return RunOutcome("failed", f"router did not listen on {host}:{port}", by_name["router"])
        time.sleep(0.05)
    cfg = BusConfig.from_scenario(sc, mode="client", role="monitor")
    with Bus(cfg) as bus:
        k = bus.keys
        alive = bus.watch_liveliness()
        obj = bus.latest(k.object_state(), bm.ObjectState, ttl_s=1e9)
        truth = bus.latest(k.plant_truth(), bm.PlantTruth, ttl_s=1e9)
        ref = bus.latest(k.object_reference(), bm.ObjectReference, ttl_s=1e9)
        n = len(sc.vehicles)
        status = [bus.latest(k.status(i), bm.AgentStatus, ttl_s=1e9) for i in range(n)]
        _start(by_name["recorder"], out_dir, env)
        while not alive.is_alive("recorder"):
            if (o := _check(kids, interrupted)) is not None:
                return o
            if time.monotonic() > deadline:
                return RunOutcome("failed", "the recorder never joined the bus", by_name["recorder"])
            time.sleep(0.05)
        if trims is not None:
            _hand_trims(kids, trims, max(1.0, deadline - time.monotonic()))
        for c in kids:
            if c.popen is None:
                _start(c, out_dir, env)
        started = time.monotonic()
        release_wall: float | None = None
        view = _View(sc, duration, n)
        live_view = not quiet and err.is_terminal
        first = view.render(None, None, None, status, alive, 0.0)
        live_cm: Any = Live(first, console=err, refresh_per_second=4) if live_view else nullcontext(_NoLive())
        with live_cm as live:
            last_plain = 0.0
            while True:
                if (o := _check(kids, interrupted)) is not None:
                    o.t_release_wall = release_wall
                    return o
                o_msg = obj.peek()
                now = time.monotonic()
                if o_msg is not None and o_msg.phase == "run" and release_wall is None:
                    release_wall = now
                if release_wall is None and now - started > startup_timeout_s:
                    return RunOutcome("failed", f"the team was not released within {startup_timeout_s:.0f} s "
                                                "(autopilots not armed in offboard)", None)
                if release_wall is not None and now - release_wall > run_timeout_s:
                    return RunOutcome("failed", f"the run did not reach {duration:g} s of scenario time within "
                                                f"{run_timeout_s:.0f} s", None, release_wall)
                if o_msg is not None and o_msg.phase == "run" and o_msg.t_run_ns >= duration * 1e9:
                    return RunOutcome("completed", "duration reached", None, release_wall)
                live.update(view.render(o_msg, truth.peek(), ref.peek(), status, alive, now - started))
                if not quiet and not err.is_terminal and now - last_plain >= 2.0:
                    last_plain = now
                    err.print(view.plain(o_msg, truth.peek(), ref.peek(), status), highlight=False)
                time.sleep(0.1)


def _check(kids: list[Child], interrupted: list[bool]) -> RunOutcome | None:
    if interrupted[0]:
        return RunOutcome("interrupted", "SIGINT/SIGTERM")
    initial = _dead(kids)
    if not initial:
        return None
    # one death often takes others with it (the plant gone → its autopilots' connections reset; an agent
    # gone → the supervisor's controlled abort): let them finish dying, then name the likeliest cause: of
    # those dead when first seen, the most upstream failed process
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        time.sleep(0.05)
        _ = [c.poll() for c in kids]
    dead = _dead(kids)
    failed = [c for c in initial if c.exit_code != 0] or [c for c in dead if c.exit_code != 0] or dead
    first = min(failed, key=lambda c: _CAUSE_ORDER.index(c.role))
    others = ", ".join(f"{c.name} (code {c.exit_code})" for c in dead if c is not first)
    reason = f"{first.name} (pid {first.pid}) exited early with code {first.exit_code}"
    return RunOutcome("failed", reason + (f"; also exited: {others}" if others else ""), first)


def _dead(kids: list[Child]) -> list[Child]:
    return [c for c in kids if c.popen is not None and not c.stopped_by_us and c.poll() is not None]


def _start(c: Child, out_dir: Path, env: Mapping[str, str]) -> None:
    c.out_path = out_dir / "logs" / f"{c.name}.out"
    c.err_path = out_dir / "logs" / f"{c.name}.err"
    fo, fe = open(c.out_path, "wb"), open(c.err_path, "wb")  # noqa: SIM115 - closed in _stop_all
    c._files = [fo, fe]
    c.popen = subprocess.Popen(c.argv, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, env=dict(env),
                               start_new_session=True)
    pids = out_dir / "processes.json"
    table = json.loads(pids.read_text()) if pids.exists() else {}
    table[c.name] = {"pid": c.popen.pid, "argv": c.argv}
    tmp = pids.with_suffix(".tmp")
    tmp.write_text(json.dumps(table, indent=1))
    tmp.replace(pids)


def _stop_all(kids: list[Child]) -> None:
    """Stop every started child by pid, in :data:`STOP_ORDER`, escalating SIGINT → SIGTERM → SIGKILL."""
    for role in STOP_ORDER:
        group = [c for c in kids if c.role == role and c.popen is not None]
        for sig, grace in ((signal.SIGINT, _GRACE_S[0]), (signal.SIGTERM, _GRACE_S[1]), (signal.SIGKILL, 10.0)):
            running = [c for c in group if c.poll() is None]
            if not running:
                break
            for c in running:
                c.stopped_by_us = True
                c.signals_sent.append(sig.name)
                _signal_group(c, sig)
            end = time.monotonic() + grace
            while time.monotonic() < end and any(c.poll() is None for c in running):
                time.sleep(0.02)
        for c in group:
            c.stopped_by_us = True
            if c.popen is not None and c.poll() is None:
                c.exit_code = c.popen.wait()
    for c in kids:
        for f in c._files:
            f.close()


def _flag_value(argv: list[str], flag: str) -> str | None:
    return argv[argv.index(flag) + 1] if flag in argv[:-1] else None


def _signal_group(c: Child, sig: signal.Signals) -> None:
    """Signal the child's process group (its own session); only while the child is unreaped, so its
    pid (= the group id) cannot have been reused."""
    if c.popen is None or c.popen.returncode is not None:
        return
    try:
        os.killpg(c.popen.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


@contextmanager
def _interrupt_flag() -> Iterator[list[bool]]:
    flag = [False]

    def handler(signum: int, frame: FrameType | None) -> None:
        flag[0] = True

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(qmhil.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("RUST_LOG", "error")
    env[PARENT_ENV] = str(os.getpid())  # children ask for SIGTERM if we die (qmhil.procs.common.follow_parent)
    return env


def _tcp_endpoint(ep: str) -> tuple[str, int]:
    proto, _, addr = ep.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        raise ValueError(f"network.zenoh_router_endpoint {ep!r}: qmhil sitl needs a tcp/HOST:PORT endpoint")
    return (host if host not in ("0.0.0.0", "") else "127.0.0.1"), int(port)


def _port_open(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


# ---------------------------------------------------------------------------------------------- summary
def _summary(sc: Scenario, kids: list[Child], out_dir: Path, duration: float, speed: float, outcome: RunOutcome,
             wall_s: float) -> dict[str, Any]:
    mcap = out_dir / "run.mcap"
    metrics: dict[str, Any] = {}
    recording: dict[str, Any] = {"path": str(mcap)}
    try:
        rec = read_recording(mcap)
        metrics = summarize(rec, len(sc.vehicles), duration)
        recording |= {"readable": True, "messages": rec.messages, "topics": len(rec.topics)}
    except Exception as e:  # noqa: BLE001 - a broken recording is reported, not raised
        recording |= {"readable": False, "error": f"{type(e).__name__}: {e}"}
    processes = {}
    for c in kids:
        processes[c.name] = {"pid": c.pid, "exit_code": c.exit_code, "signals": c.signals_sent,
                             "stats": c.stats()}  # fmt: skip
    plant_argv = next(c for c in kids if c.role == "plant").argv
    lag_arg = next((a for a in plant_argv if a.startswith("--node-lag=")), "--node-lag=0")
    return {
        "scenario": sc.name, "seed": sc.random_seed, **metrics,
        "sitl": {
            "ended": outcome.ended, "reason": outcome.reason, "speed": speed, "requested_duration_s": duration,
            "node_lockstep": "--no-node-lockstep" not in plant_argv, "node_lag": int(lag_arg.partition("=")[2]),
            "autopilot_backend": _flag_value(next(c for c in kids if c.role == "agent").argv, "--autopilot-backend"),
            "wall_s": round(wall_s, 3), "processes_started": sum(1 for c in kids if c.popen is not None),
            "pace": pace_verdict(speed, metrics.get("realtime_factor")),
            "recording": recording, "loops": _loops(processes), "latency_us": _latency(processes),
            "security": _security(sc, processes), "processes": processes,
        },
    }  # fmt: skip


PACE_TOLERANCE = 0.95
"""A run *kept pace* when its real-time factor reached this share of the requested speed."""


def pace_verdict(speed: float, realtime_factor: float | None) -> dict[str, Any]:
    """Whether the run kept the requested ``--speed``: the plant paces the simulated clock against the wall
    clock, but in lockstep it also waits for every autopilot (and node) answer, so a machine too slow for the
    team slows the whole world down instead of dropping ticks."""
    kept = realtime_factor is not None and realtime_factor >= PACE_TOLERANCE * speed
    return {"requested_speed": speed, "achieved_speed": realtime_factor, "kept": kept}


def _security(sc: Scenario, processes: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """What was on (``[security]``) and what it stopped: the autopilots' signing drops and the agents' gate
    rejections, per process (docs/security.md)."""
    from qmhil.security.setup import keys_dir

    s = sc.security
    drops: dict[str, Any] = {}
    for name, p in processes.items():
        st = p.get("stats") or {}
        if name.startswith("px4-mock"):
            drops[name] = {k: st.get(k) for k in ("unsigned_rejected", "bad_signature", "replayed", "stale_timestamp")}
        elif name.startswith("agent"):
            drops[name] = {"gate_rejected": st.get("gate_rejected"), "bad_packets": st.get("bad_packets")}
    return {"signing": s.signing, "zenoh_auth": s.zenoh_auth, "allow_unsigned_gcs_readonly":
            s.allow_unsigned_gcs_readonly, "keys_dir": str(keys_dir(sc)), "rejected": drops}


def _latency(processes: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Round trips the plant measured (wall clock, µs): HIL lockstep to the autopilots, and the bus cues
    (sensor data out → the node's answer in) to the agents and the supervisor."""
    st = (processes.get("plant") or {}).get("stats") or {}
    out: dict[str, Any] = {"plant_autopilots_hil": {"p50": st.get("lockstep_wait_us_p50"),
                                                    "p99": st.get("lockstep_wait_us_p99")}}
    for role, v in ((st.get("node_lockstep") or {}).get("round_trip_us") or {}).items():
        out[f"plant_{role}s_bus" if role == "agent" else f"plant_{role}_bus"] = v
    return out


def _loops(processes: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per process: achieved loop rate (wall and shared clock) and the share of ticks later than a period."""
    out: dict[str, Any] = {}
    for name, p in processes.items():
        st = p.get("stats") or {}
        loop = st.get("loop") or st.get("lockstep")
        if loop:
            out[name] = {k: loop.get(k) for k in ("rate_hz_wall", "rate_hz_sim", "late_share", "compute_us_p50",
                                                   "compute_us_p99")}  # fmt: skip
        elif "hil_hz_wall" in st:
            out[name] = {"rate_hz_wall": st["hil_hz_wall"]}
    return out


# ---------------------------------------------------------------------------------------------- display
class _NoLive:
    def update(self, _renderable: Any) -> None:
        pass


class _View:
    def __init__(self, sc: Scenario, duration: float, n: int) -> None:
        self.sc = sc
        self.duration = duration
        self.n = n

    def _header(self, o: bm.ObjectState | None, truth: bm.PlantTruth | None, ref: bm.ObjectReference | None) -> str:
        if o is None:
            return f"{self.sc.name}: starting"
        t = o.t_run_ns * 1e-9
        err = ""
        if truth is not None and ref is not None:
            err = f"  object error {np.linalg.norm(np.subtract(truth.object_p_W, ref.p_W)) * 100:.1f} cm"
        rtf = f"  RTF {truth.realtime_factor:.2f}" if truth is not None and truth.realtime_factor else ""
        slips = f"  slips {truth.slip_events}" if truth is not None else ""
        return f"{self.sc.name} [{o.phase}] sim {t:.2f}/{self.duration:g} s{err}{rtf}{slips}"

    def render(self, o: bm.ObjectState | None, truth: bm.PlantTruth | None, ref: bm.ObjectReference | None,
               status: list[Any], alive: Any, elapsed: float) -> Group:
        table = Table(box=None, pad_edge=False)
        for col in ("vehicle", "agent", "control", "autopilot", "link", "|f - f_d| N", "loop Hz"):
            table.add_column(col)
        for i in range(self.n):
            s: bm.AgentStatus | None = status[i].peek()
            up = alive.is_alive("agent", i)
            if s is None:
                table.add_row(str(i), "up" if up else "-", "-", "-", "-", "-", "-")
                continue
            ferr = "-"
            if truth is not None and i < len(truth.contact_f_e_W):
                ferr = f"{np.linalg.norm(np.subtract(truth.contact_f_e_W[i], s.f_d_W)):.2f}"
            link = "ok" if s.link_healthy else "LOST"
            table.add_row(str(i), "up" if up else "DOWN", s.control, f"{s.mode}{' armed' if s.armed else ''}",
                          f"{link} {s.link_state}", ferr, f"{s.loop.rate_hz_wall:.0f}")
        return Group(Text(self._header(o, truth, ref) + f"  ({elapsed:.0f} s)"), table)

    def plain(self, o: bm.ObjectState | None, truth: bm.PlantTruth | None, ref: bm.ObjectReference | None,
              status: list[Any]) -> str:
        modes = []
        for i in range(self.n):
            s = status[i].peek()
            modes.append(f"{i}:{s.control}/{s.mode}" if s is not None else f"{i}:-")
        return self._header(o, truth, ref) + "  " + " ".join(modes)
