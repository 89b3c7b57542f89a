"""Issue 16's two intruder trials against ``qmhil sitl`` with signing and authentication on (the defaults),
in one short transport run (``--node-lag 1 --duration 6``), from this test process on loopback:

* a stranger on the bus publishes ``vehicle/1/setpoint`` with 3x the force and a newer ``seq`` for 3 s:
  without credentials it cannot open a session at all; with a companion computer's credentials (agent 2's)
  the router's access control drops every put (none is recorded, none reaches agent 1's gate); with the
  supervisor's leaked credentials the puts get through and agent 1's input gate rejects every one
  (``jump``) and counts it;
* a stranger sends three unsigned ``COMMAND_LONG(MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)`` to vehicle 1's
  autopilot port: the mock drops and counts each one and stays armed.

The run completes with 0 slips and every child exits 0.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from sitl_helpers import kill_all, loopback_overrides, start_sitl, wait_for

from qmhil.bus import messages as bm
from qmhil.bus.keys import TeamKeys
from qmhil.bus.session import Bus, BusConfig, qos_for
from qmhil.link.codec import MavCodec, mavlink
from qmhil.recording import Recording
from qmhil.security.keys import default_keys_dir, zenoh_client_config

pytestmark = pytest.mark.slow

DURATION_S = 6.0
ATTACK_S = 3.0
FORGED_SEQ = 1_000_000  # the leaked-supervisor stranger: seq + this (newer than the supervisor's)
DENIED_SEQ = 2_000_000  # the agent-2 stranger: seq + this
VEHICLE = 1


class Stranger:
    """The bus intruders (threads of this process) and the MAVLink one, with what each managed to do."""

    def __init__(self, endpoint: str, keys: Path, autopilot_port: int) -> None:
        self.endpoint, self.keys, self.autopilot_port = endpoint, keys, autopilot_port
        self.k = TeamKeys("transport")
        self.no_credentials_refused: bool | None = None
        self.forged_sent = 0
        self.denied_sent = 0
        self.disarms_sent = 0
        self.errors: list[str] = []

    def _bus(self, role: str, index: int = 0) -> Bus:
        cfg = BusConfig("transport", "client", (self.endpoint,), (),
                        config_file=str(zenoh_client_config(self.keys, role, index)))
        return Bus(cfg, open_timeout_s=5.0)

    def try_without_credentials(self) -> None:
        try:
            with Bus(BusConfig("transport", "client", (self.endpoint,), (), use_env_config=False),
                     open_timeout_s=1.0):
                self.no_credentials_refused = False
        except zenoh.ZError:
            self.no_credentials_refused = True

    def forge_setpoints(self) -> None:
        """3x the force, a newer seq, the genuine stamp: through the supervisor's and agent 2's sessions."""
        q = qos_for("vehicle/setpoint")
        key = self.k.setpoint(VEHICLE)
        try:
            with self._bus("monitor") as reader, self._bus("supervisor") as leaked, self._bus("agent", 2) as other:
                pub = leaked.session.declare_publisher(key, congestion_control=q.congestion_control,
                                                       priority=q.priority, express=q.express)
                pub2 = other.session.declare_publisher(key, congestion_control=q.congestion_control,
                                                       priority=q.priority, express=q.express)
                end = [time.monotonic() + ATTACK_S]

                def on_genuine(sample: Any) -> None:
                    try:
                        msg = bm.decode(sample.payload.to_bytes(), bm.VehicleSetpoint)
                    except bm.MessageError:
                        return
                    if msg.seq >= FORGED_SEQ or time.monotonic() > end[0]:
                        return  # our own forgery coming back, or the attack is over
                    forged = msgspec.structs.replace(msg, f_e_d_W=tuple(3.0 * x for x in msg.f_e_d_W),
                                                     seq=msg.seq + FORGED_SEQ)
                    pub.put(bm.encode(forged))
                    self.forged_sent += 1
                    moved = tuple(x + 5.0 for x in msg.p_o_W)
                    pub2.put(bm.encode(msgspec.structs.replace(forged, p_o_W=moved, seq=msg.seq + DENIED_SEQ)))
                    self.denied_sent += 1

                reader.session.declare_subscriber(key, on_genuine)
                time.sleep(ATTACK_S + 0.5)
        except Exception as e:  # noqa: BLE001 - reported by the test
            self.errors.append(f"{type(e).__name__}: {e}")

    def send_disarms(self) -> None:
        """Three unsigned COMMAND_LONG(ARM_DISARM, 0, 21196) to vehicle 1's autopilot (sysid 2), 0.3 s apart."""
        gcs = MavCodec(255, 190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(3):
                frame = gcs.pack(mavlink.MAVLINK_MSG_ID_COMMAND_LONG, 0, VEHICLE + 1, 1,
                                 mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                s.sendto(frame, ("127.0.0.1", self.autopilot_port))
                self.disarms_sent += 1
                time.sleep(0.3)


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, str, Path, Stranger]]:
    out = tmp_path_factory.mktemp("sitl_intruders")
    sets = loopback_overrides()
    endpoint = sets[0].split("=", 1)[1]
    autopilot_base = int(next(s for s in sets if s.startswith("network.mavlink_autopilot_port_base=")).split("=")[1])
    keys = default_keys_dir("transport")  # QMHIL_KEYS_DIR (tests/conftest.py): qmhil sitl makes them there
    stranger = Stranger(endpoint, keys, autopilot_base + VEHICLE)
    proc = start_sitl(out, DURATION_S, sets, "--node-lag", "1")
    threads: list[threading.Thread] = []
    try:
        plant_err = out / "logs" / "plant.err"
        released = wait_for(lambda: proc.poll() is not None
                            or (plant_err.exists() and "releasing the team" in plant_err.read_text()), 300.0)
        if released and proc.poll() is None:
            time.sleep(0.5)
            threads = [threading.Thread(target=f, daemon=True) for f in
                       (stranger.try_without_credentials, stranger.forge_setpoints, stranger.send_disarms)]
            for t in threads:
                t.start()
        _, err = proc.communicate(timeout=600)
        for t in threads:
            t.join(30)
        yield proc.returncode, err.decode(errors="replace"), out, stranger
    finally:
        kill_all(proc, out)


def _stats(out: Path, name: str) -> dict[str, Any]:
    summary = json.loads((out / "summary.json").read_text())
    st: dict[str, Any] = summary["sitl"]["processes"][name]["stats"]
    return st


def test_the_run_completes_with_no_slip(trial: tuple[int, str, Path, Stranger]) -> None:
    rc, err, out, stranger = trial
    assert rc == 0, err[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sitl"]["ended"] == "completed" and summary["slip_events"] == 0
    assert all(p["exit_code"] == 0 for p in summary["sitl"]["processes"].values())
    assert not stranger.errors and stranger.forged_sent > 100 and stranger.disarms_sent == 3


def test_a_stranger_without_credentials_cannot_join_the_bus(trial: tuple[int, str, Path, Stranger]) -> None:
    assert trial[3].no_credentials_refused is True


def test_forged_setpoints_are_dropped_by_the_acl_or_rejected_by_the_gate(trial: tuple[int, str, Path, Stranger]
                                                                          ) -> None:
    _, _, out, stranger = trial
    agent = _stats(out, f"agent-{VEHICLE}")
    gate = agent["gate_rejected"]
    assert gate.get("jump", 0) > 0, gate  # the leaked supervisor's: 3x the force is no redistribution
    assert gate.get("contact", 0) == 0, gate  # agent 2's never arrived (a moved contact point would say so)
    key = f"/qmhil/transport/vehicle/{VEHICLE}/setpoint"
    seqs = [json.loads(m.data)["seq"] for m in Recording(out / "run.mcap").messages(topics=[key])]
    forged = [s for s in seqs if FORGED_SEQ <= s < DENIED_SEQ]
    assert forged and not [s for s in seqs if s >= DENIED_SEQ]  # the router dropped every one of agent 2's
    assert stranger.denied_sent > 100
    assert agent["link_state"] == "offboard_active"


def test_unsigned_disarms_are_dropped_and_counted(trial: tuple[int, str, Path, Stranger]) -> None:
    _, _, out, _ = trial
    mock = _stats(out, f"px4-mock-{VEHICLE}")
    assert mock["signing"] is True
    assert mock["unsigned_rejected"] == 3 and mock["armed"] is True and mock["failsafes"] == 0
    for i in (0, 2):
        assert _stats(out, f"px4-mock-{i}")["unsigned_rejected"] == 0
    sec = json.loads((out / "summary.json").read_text())["sitl"]["security"]
    assert sec["signing"] and sec["zenoh_auth"]
    assert sec["rejected"][f"px4-mock-{VEHICLE}"]["unsigned_rejected"] == 3
    assert os.environ.get("QMHIL_KEYS_DIR")  # the run used the test session's keys, not ~/.config
