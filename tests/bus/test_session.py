"""Bus sessions over real loopback Zenoh: a router and two clients in this process (scouting off)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import zenoh
from bus_helpers import client

import qmhil
from qmhil.bus import messages as bm
from qmhil.bus.session import Bus, BusConfig, qos_for
from qmhil.config import load_scenario

TRANSPORT = Path(qmhil.__file__).resolve().parent.parent / "configs" / "transport.toml"


def wait_for(cond: Callable[[], bool], timeout_s: float = 15.0) -> bool:
    """Poll ``cond`` (a bounded wait for delivery, not a latency assertion)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def _ft(t_ns: int, f: float = 1.0) -> bm.FtSample:
    return bm.FtSample(t_ns=t_ns, vehicle=0, f_S=(f, 0.0, 0.0))


def test_typed_pub_sub_latest_value_and_ttl(router: tuple[Bus, str]) -> None:
    _, ep = router
    with client(ep) as a, client(ep) as b:
        key = a.keys.ft(0)
        holder = b.latest(key, bm.FtSample, ttl_s=0.05)
        pub = a.publisher(key, bm.FtSample)
        assert wait_for(lambda: pub.put(_ft(1_000)) and holder.received > 0)
        for k in range(5):
            assert pub.put(_ft(2_000_000 + k, f=float(k)))
        assert wait_for(lambda: (m := holder.peek()) is not None and m.t_ns == 2_000_004)
        msg = holder.get(2_000_004 + 10_000_000)
        assert msg is not None and msg.f_S[0] == 4.0 and msg.seq >= 5
        assert holder.get(2_000_004 + 50_000_001) is None  # older than its TTL: never handed out
        assert holder.get(2_000_004 - 50_000_001) is None  # from the future beyond the TTL: clock mismatch
        assert holder.stale_reads == 2


def test_invalid_and_out_of_order_messages_are_dropped(router: tuple[Bus, str]) -> None:
    _, ep = router
    with client(ep) as a, client(ep) as b:
        key = a.keys.arm_command(0)
        holder = b.latest(key, bm.ArmCommand, ttl_s=1.0)
        pub = a.publisher(key, bm.ArmCommand)
        good = bm.ArmCommand(t_ns=100, vehicle=0, joint_torque_Nm=(1.0, 2.0))
        assert wait_for(lambda: pub.put(good) and holder.received > 0)
        assert not pub.put(bm.ArmCommand(t_ns=200, vehicle=0, joint_torque_Nm=(float("nan"), 0.0)))
        assert pub.refused == 1
        rt = {"priority": zenoh.Priority.REAL_TIME, "express": True}  # same queue as the publisher: in order
        a.session.put(key, b'{"t_ns":300,"vehicle":0,"joint_torque_Nm":[null,0.0]}', **rt)
        a.session.put(key, b"garbage", **rt)
        pub.put(bm.ArmCommand(t_ns=50, vehicle=0, joint_torque_Nm=(9.0, 9.0)))  # older than what is held
        pub.put(bm.ArmCommand(t_ns=400, vehicle=0, joint_torque_Nm=(3.0, 4.0)))
        assert wait_for(lambda: holder.rejected == 2 and holder.out_of_order == 1
                        and (m := holder.peek()) is not None and m.t_ns == 400)
        m = holder.get(400)
        assert m is not None and m.joint_torque_Nm == (3.0, 4.0)


def test_control_topics_are_real_time_express_drop(router: tuple[Bus, str]) -> None:
    _, ep = router
    seen: list[tuple[zenoh.Priority, bool, zenoh.CongestionControl]] = []
    with client(ep) as a, client(ep) as b:
        b.session.declare_subscriber(b.keys.setpoint(1), lambda s: seen.append(
            (s.priority, s.express, s.congestion_control)))
        pub = a.publisher(a.keys.setpoint(1), bm.VehicleSetpoint)
        v = (0.0, 0.0, 0.0)
        sp = bm.VehicleSetpoint(t_ns=1, vehicle=1, f_e_d_W=v, p_o_W=v, v_o_W=v, a_o_W=v, yaw_d_rad=0.0,
                                n_W=(1.0, 0.0, 0.0), p_ref_W=v, v_ref_W=v)
        assert wait_for(lambda: pub.put(sp) and len(seen) > 0)
    assert seen[0] == (zenoh.Priority.REAL_TIME, True, zenoh.CongestionControl.DROP)
    for kind in ("object/state", "vehicle/setpoint", "vehicle/ft", "vehicle/arm/state", "vehicle/arm/command"):
        q = qos_for(kind)
        assert (q.priority, q.express, q.congestion_control) == (
            zenoh.Priority.REAL_TIME, True, zenoh.CongestionControl.DROP)
    assert qos_for("plant/truth").congestion_control == zenoh.CongestionControl.DROP


def test_liveliness_appears_and_disappears_when_a_session_closes(router: tuple[Bus, str]) -> None:
    _, ep = router
    changes: list[tuple[str, bool]] = []
    with client(ep) as watcher:
        w = watcher.watch_liveliness("agent", on_change=lambda k, alive: changes.append((k, alive)))
        agent = client(ep)
        with agent:
            agent.token("agent", 2)
            assert wait_for(lambda: w.alive("agent") == {2})
        assert wait_for(lambda: w.alive("agent") == set())
        assert changes == [("qmhil/t/alive/agent/2", True), ("qmhil/t/alive/agent/2", False)]
        # history: a token declared before the watcher is reported too
        with client(ep) as sup:
            sup.token("supervisor")
            w2 = watcher.watch_liveliness()
            assert wait_for(lambda: w2.is_alive("supervisor"))


def test_teams_are_isolated(router: tuple[Bus, str]) -> None:
    _, ep = router
    with client(ep, team="red") as a, client(ep, team="blue") as b:
        mine = b.latest(b.keys.ft(0), bm.FtSample, ttl_s=1.0)
        probe = b.latest(b.keys.ft(1), bm.FtSample, ttl_s=1.0)
        pub_red = a.publisher(a.keys.ft(0), bm.FtSample)
        pub_blue = b.publisher(b.keys.ft(1), bm.FtSample)
        assert wait_for(lambda: pub_blue.put(msgspec.structs.replace(_ft(5), vehicle=1)) and probe.received > 0)
        for _ in range(20):
            pub_red.put(_ft(10))
        pub_blue.put(msgspec.structs.replace(_ft(6), vehicle=1))
        assert wait_for(lambda: (m := probe.peek()) is not None and m.t_ns == 6)
        assert mine.received == 0


def test_peers_listen_on_loopback_and_link_directly(router: tuple[Bus, str]) -> None:
    _, endpoint = router
    sc = load_scenario(TRANSPORT, {"network.zenoh_router_endpoint": endpoint, "network.zenoh_mode": "peer",
                                   "security.zenoh_auth": False})  # peers only without authentication
    cfg = BusConfig.from_scenario(sc)
    assert cfg.mode == "peer" and cfg.connect == (endpoint,) and cfg.listen == ("tcp/127.0.0.1:0",)
    remote = BusConfig.from_scenario(sc, endpoint="tcp/192.168.1.10:7447")
    assert remote.listen == ("tcp/0.0.0.0:0",)
    cfg = BusConfig("t", "peer", (endpoint,), cfg.listen)
    with Bus(cfg) as a, Bus(cfg) as b:
        got = b.latest(b.keys.ft(0), bm.FtSample, ttl_s=1e9)
        pub = a.publisher(a.keys.ft(0), bm.FtSample)
        assert wait_for(lambda: bool(pub.put(_ft(1))) and got.peek() is not None)
        # found through the router, then linked peer to peer (data no longer needs the router's hop)
        assert wait_for(lambda: str(b.session.zid()) in {str(z) for z in a.session.info.peers_zid()})
