"""The PX4 mock autopilot as a SITL process: :class:`~firmware_mocks.px4.Px4Mock` between two sockets.

Like PX4 SITL instance ``i``: a TCP *client* of the simulator on ``network.simulator_port_base + i``
(HIL in, HIL_ACTUATOR_CONTROLS out, lockstep), and the offboard/API MAVLink link on UDP, bound to
``network.mavlink_autopilot_port_base + i`` and sending to ``network.mavlink_agent_port_base + i``
(14580+i → 14540+i). Optionally a GCS link (bound 18570+i, sending to ``network.mavlink_gcs_port``).
So a real PX4 SITL binary is a drop-in replacement for this process.

The mock's clock is the simulator's: it advances with every HIL_SENSOR, and MAVLink datagrams are
handed to the mock stamped with the newest simulator time. System id ``i + 1``, component 1. With
``security.signing`` it loads vehicle ``i``'s key from the team's keys (PX4 reads its SD card's) and
enforces PX4's signing policy; its stats line counts what it dropped.
"""

from __future__ import annotations

import argparse
import math
import select
import socket
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

from firmware_mocks.px4 import Px4Mock, Px4MockConfig
from qmhil.config import ConfigError, Scenario, load_scenario
from qmhil.link.codec import SigningConfig
from qmhil.nodes.autopilot import autopilot_params, hover_trim_integrator
from qmhil.procs.common import emit_stats, log, stop_on_signals
from qmhil.security.setup import autopilot_signing, wall_clock_offset_10us

if TYPE_CHECKING:
    from qmhil.plant import Plant, PlantState

__all__ = ["bench_trim", "bench_trims", "cli", "main", "mock_config"]

_GCS_LOCAL_BASE = 18570


def mock_config(sc: Scenario, instance: int, *,
                bench_rate_integrator: tuple[float, float, float] | None = None, gcs: bool = True,
                signing: SigningConfig | None = None) -> Px4MockConfig:
    """The mock for vehicle ``instance``: gains and geometry from the scenario, failsafe parameters set;
    ``bench_rate_integrator`` as :class:`~firmware_mocks.px4.Px4MockConfig`'s (see :func:`bench_trim`).
    MAVLink links ``api`` and (if ``gcs``) ``gcs``: without a GCS link the mock composes no GCS telemetry.
    ``signing``: the vehicle's key (:func:`qmhil.security.setup.autopilot_signing`; None: unsigned); the GCS
    link takes unsigned read-only traffic if ``security.allow_unsigned_gcs_readonly``."""
    v = sc.vehicles[instance]
    mass = v.base_mass_kg + sum(link.mass_kg for link in v.links)
    params: dict[str, float | int] = {
        "COM_OF_LOSS_T": sc.autopilot.com_of_loss_t_s,
        "COM_OBL_RC_ACT": sc.autopilot.com_obl_rc_act,
    }
    readonly = ("gcs",) if sc.security.allow_unsigned_gcs_readonly else ()
    return Px4MockConfig(sysid=instance + 1, compid=1, controller=autopilot_params(sc, instance),
                         control_rate_hz=sc.rates.autopilot_hz, mass_kg=mass, params=params,
                         endpoints=("api", "gcs") if gcs else ("api",),
                         bench_rate_integrator=bench_rate_integrator, signing=signing,
                         unsigned_readonly_endpoints=readonly)  # fmt: skip


def bench_trim(sc: Scenario, instance: int, plant: Plant | None = None, ps: PlantState | None = None
               ) -> tuple[float, float, float]:
    """The rate integrator of vehicle ``instance``'s trimmed hover at the scenario's initial condition (the
    team grasping the object at rest, preloaded), which the runs start from in process and in SITL.
    ``plant`` and its initial state ``ps``: the caller's, if it has them (built here otherwise)."""
    if plant is None or ps is None:
        from qmhil.plant import Plant
        from qmhil.procs.plant import initial_plant_state

        plant = Plant(sc)
        ps = initial_plant_state(sc, plant)
    return hover_trim_integrator(autopilot_params(sc, instance), plant.vehicles[instance].qm,
                                 ps.vehicles[instance].q, ps.contacts[instance].f_e_W)


def bench_trims(sc: Scenario) -> list[tuple[float, float, float]]:
    """:func:`bench_trim` of every vehicle, from one plant (what ``qmhil sitl`` hands its mocks)."""
    from qmhil.plant import Plant
    from qmhil.procs.plant import initial_plant_state

    plant = Plant(sc)
    ps = initial_plant_state(sc, plant)
    return [bench_trim(sc, i, plant, ps) for i in range(len(sc.vehicles))]


def main(scenario: Scenario, instance: int, *, gcs: bool = False,
         bench_rate_integrator: tuple[float, float, float] | None = None) -> int:
    """Run mock autopilot ``instance`` until SIGINT/SIGTERM or the simulator closes the connection (exit 0);
    exit 3 if the connection breaks. ``bench_rate_integrator``: the trimmed hover's, if the caller has it (the
    mock computes it otherwise: the team's plant and its initial allocation, ≈ 1.5 s of imports and set-up)."""
    sc = scenario
    if not 0 <= instance < len(sc.vehicles):
        raise ConfigError(f"--instance {instance}: the scenario has {len(sc.vehicles)} vehicles")
    net = sc.network
    name = f"px4-mock {instance}"
    signing = autopilot_signing(sc, instance, wall_clock_offset_10us())  # the vehicle's key, as PX4's SD card
    trim = bench_rate_integrator if bench_rate_integrator is not None else bench_trim(sc, instance)
    mock = Px4Mock(mock_config(sc, instance, bench_rate_integrator=trim, gcs=gcs, signing=signing))
    api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    api.bind((net.host, net.mavlink_autopilot_port_base + instance))
    api.setblocking(False)
    api_remote = (net.host, net.mavlink_agent_port_base + instance)
    gcs_sock: socket.socket | None = None
    if gcs:
        gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs_sock.bind((net.host, _GCS_LOCAL_BASE + instance))
        gcs_sock.setblocking(False)
    stats: dict[str, Any] = {"hil_steps": 0, "udp_in": 0, "udp_out": 0}
    with stop_on_signals() as stop:
        try:
            sim = _connect(net.host, net.simulator_port_base + instance, stop)
            if sim is None:
                emit_stats("px4-mock", instance, {"stopped": "before the simulator accepted"})
                return 0
            log(name, f"simulator connected; MAVLink api udp {api.getsockname()[1]} -> {api_remote[1]}")
            rc = _loop(mock, sim, api, api_remote, gcs_sock, (net.host, net.mavlink_gcs_port), stop, stats, name)
            sim.close()
        finally:
            api.close()
            if gcs_sock is not None:
                gcs_sock.close()
    c = mock.counters
    stats |= {
        "nav_state": mock.nav_state.value, "armed": mock.armed, "failsafes": c.failsafes,
        "setpoints_accepted": c.setpoints_accepted, "setpoints_used": c.setpoints_used,
        "setpoints_rejected": c.setpoints_rejected, "control_steps": c.control_steps,
        "bad_packets": {k: v.bad_total for k, v in mock.codec_stats.items()},
        "signing": mock.signing_active, "unsigned_rejected": c.unsigned_rejected, "bad_signature": c.bad_signature,
        "replayed": c.replayed, "stale_timestamp": c.stale_timestamp, "commands": c.commands,
    }  # fmt: skip
    emit_stats("px4-mock", instance, stats)
    return rc


def _loop(mock: Px4Mock, sim: socket.socket, api: socket.socket, api_remote: tuple[str, int],
          gcs: socket.socket | None, gcs_remote: tuple[str, int], stop: threading.Event, stats: dict[str, Any],
          name: str) -> int:
    """Serve the sockets until stopped. Per wake-up: MAVLink datagrams first (a setpoint that arrived with the
    next HIL_SENSOR is in force for that step), then the simulator's bytes, then everything the mock queued."""
    udp = [(s.fileno(), s, ep) for s, ep in ((api, "api"), (gcs, "gcs")) if s is not None]
    sim_fd = sim.fileno()
    poller = select.poll()
    for fd in (sim_fd, *(u[0] for u in udp)):
        poller.register(fd, select.POLLIN)
    wall0: float | None = None
    counters = mock.counters
    while not stop.is_set():
        ready = [fd for fd, _ in poller.poll(200)]  # any event (also POLLHUP/POLLERR): the recv says what
        sim_ready = sim_fd in ready
        e = mock.estimate
        now_ns = e.t_ns if e is not None else 0
        for fd, s, ep in udp:
            if fd not in ready:
                continue
            # With simulator bytes waiting, drain the socket (every datagram so far goes before the HIL step);
            # otherwise one datagram per wake-up: the next poll reports the rest, and no recv ends in EAGAIN.
            for _ in range(64 if sim_ready else 1):
                try:
                    d, _addr = s.recvfrom(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                stats["udp_in"] += 1
                mock.receive(d, now_ns, ep)
        if sim_ready:
            try:
                data = sim.recv(65536)
            except ConnectionResetError:
                data = b""  # the simulator closed with our last reply unread: it ended the session too
            except OSError as err:
                log(name, f"simulator connection lost: {err}")
                return 3
            if not data:  # the simulator ended the session (as PX4 SITL, the autopilot stops too)
                log(name, "simulator closed the connection: stopping")
                return 0
            before = counters.sim_messages
            mock.receive_sim(data)
            if counters.sim_messages != before:
                if wall0 is None:
                    wall0 = time.monotonic()
                stats["hil_steps"] += 1
        if mock.events:
            for ev in mock.drain_events():
                log(name, f"t={ev.t_ns * 1e-9:.3f} {ev.kind}: {ev.text}")
        for ep, d in mock.outbox():
            try:
                if ep == "sim":
                    sim.sendall(d)
                elif ep == "api":
                    api.sendto(d, api_remote)
                    stats["udp_out"] += 1
                elif ep == "gcs" and gcs is not None:
                    gcs.sendto(d, gcs_remote)
            except (ConnectionRefusedError, BlockingIOError):
                pass  # nobody listening on the UDP peer yet (ICMP unreachable): like PX4, keep going
            except (BrokenPipeError, ConnectionResetError):
                if ep == "sim":  # the simulator ended the session while our reply was in flight
                    log(name, "simulator closed the connection: stopping")
                    return 0
            except OSError as err:
                if ep == "sim":
                    log(name, f"simulator connection lost: {err}")
                    return 3
    if wall0 is not None:
        stats["hil_hz_wall"] = stats["hil_steps"] / max(time.monotonic() - wall0, 1e-9)
    return 0


def _connect(host: str, port: int, stop: threading.Event) -> socket.socket | None:
    while not stop.is_set():
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.connect((host, port))
        except OSError:
            s.close()
            time.sleep(0.1)
            continue
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return s
    return None


def cli(argv: list[str] | None = None) -> int:
    """``qmhil-px4-mock SCENARIO --instance I`` (also ``python -m qmhil.sitl.px4_sitl``)."""
    import json

    p = argparse.ArgumentParser(prog="qmhil-px4-mock", description="PX4-personality mock autopilot for SITL")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--instance", "-i", type=int, required=True, help="vehicle index (0-based)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario field")
    p.add_argument("--gcs", action="store_true", help="also serve a GCS link (udp 18570+i -> network.mavlink_gcs_port)")
    p.add_argument("--bench-trim", metavar="X,Y,Z", help="the trimmed hover's rate integrator (rad/s², body FRD), "
                   "as qmhil sitl computes it once for every mock (default: computed here from the scenario)")
    args = p.parse_args(argv)
    trim: tuple[float, float, float] | None = None
    if args.bench_trim is not None:
        try:
            x, y, z = (float(v) for v in args.bench_trim.split(","))
        except ValueError:
            x = y = z = math.nan
        if not all(map(math.isfinite, (x, y, z))):
            print(f"qmhil-px4-mock: --bench-trim {args.bench_trim!r}: expected three finite numbers X,Y,Z",
                  file=sys.stderr)
            return 2
        trim = (x, y, z)
    overrides: dict[str, Any] = {}
    for item in args.set:
        key, _, raw = item.partition("=")
        try:
            overrides[key] = json.loads(raw)
        except json.JSONDecodeError:
            overrides[key] = raw
    try:
        return main(load_scenario(args.scenario, overrides), args.instance, gcs=args.gcs, bench_rate_integrator=trim)
    except ConfigError as e:
        print(f"qmhil-px4-mock: config error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(cli())
