"""The generated Zenoh router config, on real sessions over loopback: authentication refuses strangers, and
the access control gives each role only its keys (a denied put never reaches a subscriber)."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from qmhil.bus import keys as bk
from qmhil.bus.session import Bus, BusConfig
from qmhil.security.acl import BENCH_KEYS, role_grants, role_user
from qmhil.security.keys import init_keys, zenoh_client_config, zenoh_router_config

TEAM = "acl"
K = bk.TeamKeys(TEAM)
SETTLE_S = 0.5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Team:
    keys: Path
    endpoint: str
    router: Bus
    opened: list[Bus] = field(default_factory=list)

    def session(self, role: str, index: int = 0, config: Path | None = None) -> Bus:
        path = config if config is not None else zenoh_client_config(self.keys, role, index)
        bus = Bus(BusConfig(TEAM, "client", (self.endpoint,), (), config_file=str(path)), open_timeout_s=2.0)
        bus.__enter__()
        self.opened.append(bus)
        return bus


@pytest.fixture(scope="module")
def team(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Team]:
    keys = tmp_path_factory.mktemp("acl-keys")
    init_keys(keys, TEAM, 3)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = Bus(BusConfig(TEAM, "router", (), (endpoint,), config_file=str(zenoh_router_config(keys))))
    with router:
        router.token("router")
        t = Team(keys, endpoint, router)
        yield t
        for b in t.opened:
            b.close()


class Inbox:
    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, key: str, data: bytes) -> None:
        with self.lock:
            self.got.append((key, data))

    def payloads(self) -> set[bytes]:
        with self.lock:
            return {d for _, d in self.got}


def _wait(cond: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _open_fails(t: Team, config: Path | None) -> bool:
    cfg = BusConfig(TEAM, "client", (t.endpoint,), (), use_env_config=False,
                    config_file=str(config) if config is not None else None)
    try:
        with Bus(cfg, open_timeout_s=1.0):
            return False
    except zenoh.ZError:
        return True


def test_no_or_wrong_credentials_cannot_open_a_session(team: Team, tmp_path: Path) -> None:
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{"transport": {"auth": {"usrpwd": {"user": "supervisor", "password": "guess"}}}}')
    nobody = tmp_path / "nobody.json5"
    nobody.write_text('{"transport": {"auth": {"usrpwd": {"user": "intruder", "password": "x"}}}}')
    assert _open_fails(team, None)
    assert _open_fails(team, wrong)
    assert _open_fails(team, nobody)
    assert not _open_fails(team, zenoh_client_config(team.keys, "recorder"))  # the right ones do


def test_agent_cannot_publish_another_vehicles_status_or_a_setpoint(team: Team) -> None:
    recorder, sup, monitor = team.session("recorder"), team.session("supervisor"), team.session("monitor")
    a1, a2 = team.session("agent", 1), team.session("agent", 2)
    everything = Inbox()  # every put that left its session and passed the router
    monitor.subscribe_raw(K.all(), everything)
    a1_setpoints, a2_setpoints = Inbox(), Inbox()
    a1.subscribe_raw(K.setpoint(1), a1_setpoints)
    a2.subscribe_raw(K.setpoint(2), a2_setpoints)
    time.sleep(SETTLE_S)
    puts = [
        (a1, K.status(2), b"a1 forges vehicle 2's status"),
        (a1, K.setpoint(1), b"a1 forges its own setpoint"),
        (a1, K.setpoint(2), b"a1 forges vehicle 2's setpoint"),
        (a1, K.object_state(), b"a1 forges the object state"),
        (a2, K.arm_command(1), b"a2 drives vehicle 1's arm"),
        (recorder, K.status(1), b"the recorder publishes"),
        (a1, K.status(1), b"a1's own status"),  # allowed: the positive control
        (sup, K.setpoint(1), b"the supervisor's setpoint to 1"),
        (sup, K.setpoint(2), b"the supervisor's setpoint to 2"),
    ]
    pubs = [(bus.session.declare_publisher(key), data) for bus, key, data in puts]
    time.sleep(SETTLE_S)
    for pub, data in pubs:
        pub.put(data)
    allowed = {b"a1's own status", b"the supervisor's setpoint to 1", b"the supervisor's setpoint to 2"}
    assert _wait(lambda: allowed <= everything.payloads())
    time.sleep(SETTLE_S)
    assert everything.payloads() == allowed  # every denied put was dropped at the router
    assert a2_setpoints.payloads() == {b"the supervisor's setpoint to 2"}
    # a1's own session delivers its own puts to itself locally (never through the router): only there
    assert a1_setpoints.payloads() == {b"the supervisor's setpoint to 1", b"a1 forges its own setpoint"}


def test_an_agent_cannot_read_another_vehicles_setpoint(team: Team) -> None:
    sup, a1 = team.session("supervisor"), team.session("agent", 1)
    spy = Inbox()
    a1.subscribe_raw(K.setpoint(0), spy)
    time.sleep(SETTLE_S)
    pub = sup.session.declare_publisher(K.setpoint(0))
    time.sleep(SETTLE_S)
    for _ in range(5):
        pub.put(b"for vehicle 0 only")
    time.sleep(SETTLE_S)
    assert spy.payloads() == set()


def test_liveliness_tokens_are_per_role(team: Team) -> None:
    rec, a1, sup = team.session("recorder"), team.session("agent", 1), team.session("supervisor")
    watch = rec.watch_liveliness()
    a1_watch = a1.watch_liveliness("supervisor")
    a1.token("supervisor", 7)  # an agent pretending to be a supervisor
    a1.token("agent", 1)
    sup.token("supervisor", 0)
    assert _wait(lambda: watch.is_alive("agent", 1) and watch.is_alive("supervisor", 0))
    assert _wait(lambda: a1_watch.is_alive("supervisor", 0))
    assert watch.is_alive("router", 0)
    time.sleep(SETTLE_S)
    assert not watch.is_alive("supervisor", 7)


def test_every_key_the_processes_use_is_granted_to_its_role() -> None:
    """Each (key, publisher, subscribers) the processes use (qmhil/bus/keys.py, the procs' declarations)."""
    g = role_grants(TEAM, 3)
    n = 3

    def covered(patterns: tuple[str, ...], key: str) -> bool:
        return any(zenoh.KeyExpr(p).includes(zenoh.KeyExpr(key)) for p in patterns)

    uses: list[tuple[str, str, list[str]]] = [
        (K.object_state(), "plant", ["supervisor", "recorder", "monitor"]),
        (K.object_reference(), "supervisor", ["recorder", "monitor"]),
        (K.allocation(), "supervisor", ["plant", "recorder"]),
        (K.plant_truth(), "plant", ["recorder", "monitor"]),
        (f"{BENCH_KEYS[:-3]}/1/ping", "monitor", ["monitor"]),
    ]
    for i in range(n):
        agent = role_user("agent", i)
        uses += [
            (K.setpoint(i), "supervisor", [agent, "recorder"]),
            (K.status(i), agent, ["recorder", "monitor"]),
            (K.params(i), agent, ["recorder"]),
            (f"{K.prefix}/vehicle/{i}/mavlink", agent, ["recorder"]),
            (K.ft(i), "plant", [agent, "recorder"]),
            (K.arm_state(i), "plant", [agent, "recorder"]),
            (K.arm_command(i), agent, ["plant", "recorder"]),
        ]
    for key, publisher, readers in uses:
        owners = [u for u, gr in g.items() if covered(gr.publish, key)]
        assert owners == [publisher], (key, owners)
        for r in readers:
            assert covered(g[r].subscribe, key), (key, r)
    tokens = [(K.alive("supervisor"), "supervisor"), (K.alive("plant"), "plant"), (K.alive("recorder"), "recorder")]
    tokens += [(K.alive("agent", i), role_user("agent", i)) for i in range(n)]
    for key, owner in tokens:
        assert [u for u, gr in g.items() if covered(gr.tokens, key)] == [owner], key
    assert covered(g["agent-0"].watch, K.alive("supervisor")) and covered(g["supervisor"].watch, K.alive("agent", 2))
    assert not g["recorder"].publish  # the recorder only subscribes
