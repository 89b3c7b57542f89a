"""The scenario's ``[security]`` table: closed by default, peers refused with authentication, and what
``qmhil sitl`` asks of its children."""

from __future__ import annotations

from pathlib import Path

import pytest

from qmhil.bus.session import BusConfig
from qmhil.config import ConfigError, load_scenario
from qmhil.security.keys import init_keys, zenoh_client_config, zenoh_router_config
from qmhil.security.setup import agent_signing, autopilot_signing, inprocess_key, keys_dir
from qmhil.sitl.orchestrator import child_commands

ROOT = Path(__file__).resolve().parents[2]
TRANSPORT = ROOT / "configs" / "transport.toml"


def test_closed_by_default() -> None:
    s = load_scenario(TRANSPORT).security
    assert s.signing and s.zenoh_auth and s.allow_unsigned_gcs_readonly and s.keys_dir == ""


def test_peers_are_refused_with_authentication() -> None:
    with pytest.raises(ConfigError, match="zenoh_mode: 'peer' with security.zenoh_auth"):
        load_scenario(TRANSPORT, {"network.zenoh_mode": "peer"})
    assert load_scenario(TRANSPORT, {"network.zenoh_mode": "peer", "security.zenoh_auth": False})


def test_sitl_children_are_clients_with_auth_and_peers_without(tmp_path: Path) -> None:
    sc = load_scenario(TRANSPORT)
    kids = child_commands(sc, sc.source, [], tmp_path, 1.0)
    assert not any("network.zenoh_mode=peer" in a for c in kids for a in c.argv)
    open_sc = load_scenario(TRANSPORT, {"security.zenoh_auth": False})
    kids = child_commands(open_sc, open_sc.source, ["security.zenoh_auth=false"], tmp_path, 1.0)
    assert all("network.zenoh_mode=peer" in c.argv for c in kids)


def test_sessions_take_their_roles_credentials(tmp_path: Path) -> None:
    sc = load_scenario(TRANSPORT, {"security.keys_dir": str(tmp_path / "k")})
    init_keys(keys_dir(sc), sc.team.name, len(sc.vehicles))
    d = keys_dir(sc)
    assert BusConfig.from_scenario(sc, role="agent", index=2).config_file == str(zenoh_client_config(d, "agent", 2))
    assert BusConfig.from_scenario(sc, mode="router").config_file == str(zenoh_router_config(d))
    assert BusConfig.from_scenario(sc).config_file is None  # no role: no credentials (the router refuses it)
    off = load_scenario(TRANSPORT, {"security.zenoh_auth": False})
    assert BusConfig.from_scenario(off, role="supervisor").config_file is None
    missing = load_scenario(TRANSPORT, {"security.keys_dir": str(tmp_path / "none")})
    with pytest.raises(ConfigError, match="qmhil keys init"):
        BusConfig.from_scenario(missing, role="plant")


def test_signing_configs_of_both_ends(tmp_path: Path) -> None:
    sc = load_scenario(TRANSPORT, {"security.keys_dir": str(tmp_path / "k")})
    init_keys(keys_dir(sc), sc.team.name, len(sc.vehicles))
    agent, ap = agent_signing(sc, 1, 7), autopilot_signing(sc, 1, 7)
    assert agent is not None and ap is not None and agent.secret_key == ap.secret_key
    assert agent.allow_unsigned_msgids == frozenset()  # the agent takes nothing unsigned
    assert ap.allow_unsigned_msgids  # the autopilot: PX4's allow-list
    off = load_scenario(TRANSPORT, {"security.signing": False})
    assert agent_signing(off, 1, 0) is None and autopilot_signing(off, 1, 0) is None
    assert inprocess_key(sc, 0) == inprocess_key(sc, 0) != inprocess_key(sc, 1)


def test_inprocess_links_are_signed_and_the_run_is_the_same() -> None:
    from qmhil.runner.inprocess import run_scenario, vehicle_wires

    on = load_scenario(TRANSPORT)
    off = load_scenario(TRANSPORT, {"security.signing": False})
    w = vehicle_wires(on, 0)
    assert w.link.codec.signing_enabled and w.mock.signing_active
    assert not vehicle_wires(off, 0).link.codec.signing_enabled
    a, b = run_scenario(on, duration_s=0.3), run_scenario(off, duration_s=0.3)
    assert all(link["link_signed_ok"] > 0 and link["mock_signing_drops"] == 0 for link in a.links)
    assert all(link["link_signed_ok"] == 0 for link in b.links)
    drop = {"realtime_factor", "allocation_solve_us_p50", "allocation_solve_us_p99"}  # wall-clock timings
    assert {k: v for k, v in a.summary.items() if k not in drop} == {k: v for k, v in b.summary.items()
                                                                      if k not in drop}
