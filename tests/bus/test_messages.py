"""Bus schemas: JSON round trip of every message, JSON Schema, and rejection of unusable messages."""

from __future__ import annotations

import json

import msgspec
import numpy as np
import pytest

from qmhil.bus import messages as bm
from qmhil.bus.keys import TeamKeys
from qmhil.nodes.supervisor import VehicleCommand

Q = (1.0, 0.0, 0.0, 0.0)
V = (0.1, -0.2, 0.3)


def _examples() -> list[bm.BusMessage]:
    return [
        bm.ObjectState(t_ns=10, seq=1, t_run_ns=0, phase="hold", p_W=V, v_W=V, q_W_O=Q, omega_W=V),
        bm.ObjectReference(t_ns=10, t_run_ns=5, p_W=V, v_W=V, a_W=V, q_W_O=Q, omega_W=V),
        bm.VehicleSetpoint(t_ns=3, vehicle=2, f_e_d_W=V, p_o_W=V, v_o_W=V, a_o_W=V, yaw_d_rad=0.5, n_W=(1.0, 0, 0),
                           p_ref_W=V, v_ref_W=V, pub_wall_ns=1_700_000_000_000_000_000),
        bm.AgentStatus(t_ns=4, vehicle=0, control="active", link_state="offboard_active", mode="OFFBOARD",
                       armed=True, offboard=True, link_healthy=True, f_hat_W=V, f_lpf_W=V, f_d_W=V, q_d_WB=Q,
                       thrust_norm=0.5, sigma=0.1, omega_c=3.0, joint_torque_Nm=(0.1, 0.2), timesync_rtt_ns=1000,
                       loop=bm.LoopStats(ticks=3, late=1, rate_hz_wall=199.0),
                       timing=bm.AgentTiming(setpoint_latency_us=(310.5,), telemetry_to_setpoint_us=(800.0, 900.0),
                                             compute_us=(1500.0, 1400.0))),
        bm.AutopilotParams(t_ns=4, vehicle=0, params={"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4.0},
                           missing=("MPC_THR_HOVER",)),
        bm.FtSample(t_ns=5, vehicle=1, f_S=V),
        bm.ArmState(t_ns=6, vehicle=1, theta_rad=(0.1, -0.2), theta_dot_rad_s=(0.0, 0.0)),
        bm.ArmCommand(t_ns=7, vehicle=1, joint_torque_Nm=(1.0, -1.0)),
        bm.AllocationReport(t_ns=8, t_run_ns=8, feasible=True, status="optimal", residual=0.0, solve_us=120.0,
                            wrench_W=(0, 0, -4, 0, 0, 0), m_hat_kg=0.4, forces_W=(V, V, V),
                            friction_margin_N=(1.0, 1.0, 1.0), agents_alive=(0, 1, 2)),
        bm.PlantTruth(t_ns=9, t_run_ns=9, phase="run", object_p_W=V, object_v_W=V, object_q_W_O=Q,
                      object_mass_kg=0.4, contact_f_e_W=(V, V), contact_engaged=(True, False),
                      contact_margin_N=(1.0, 0.0), env_in_contact=False, slip_events=0, contact_losses=1,
                      min_friction_margin_N=None, new_contacts_s=(0.003,), realtime_factor=1.0),
    ]


@pytest.mark.parametrize("msg", _examples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: bm.BusMessage) -> None:
    data = bm.encode(msg)
    assert json.loads(data)["v"] == bm.SCHEMA_VERSION
    back = bm.decode(data, type(msg))
    assert back == msg


def test_every_kind_has_a_type_and_a_schema() -> None:
    assert {type(m) for m in _examples()} == set(bm.MESSAGE_TYPES.values())
    for kind, cls in bm.MESSAGE_TYPES.items():
        body = bm.schema(cls)
        assert body["type"] == "object" and body["title"] == f"qmhil.bus.{cls.__name__}", kind
        assert "$ref" not in body, kind
        assert {"v", "t_ns"} <= set(body["required"]) | set(body["properties"]), kind
        assert body["properties"]["t_ns"]["type"] == "integer"
        for prop in body["properties"].values():  # only internal references, resolvable from the root
            ref = prop.get("$ref")
            assert ref is None or ref.removeprefix("#/$defs/") in body.get("$defs", {}), (kind, ref)


def test_setpoint_carries_a_vehicle_command_unchanged() -> None:
    rng = np.random.default_rng(0)
    cmd = VehicleCommand(*(rng.normal(size=3) for _ in range(4)), 0.3, *(rng.normal(size=3) for _ in range(3)))
    sp = bm.VehicleSetpoint.from_command(cmd, vehicle=1, t_ns=42)
    back = bm.decode(bm.encode(sp), bm.VehicleSetpoint).to_command()
    for a, b in zip((cmd.f_e_d_W, cmd.p_o_W, cmd.v_o_W, cmd.a_o_W, cmd.n_W, cmd.p_ref_W, cmd.v_ref_W),
                    (back.f_e_d_W, back.p_o_W, back.v_o_W, back.a_o_W, back.n_W, back.p_ref_W, back.v_ref_W),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.yaw_d_rad == cmd.yaw_d_rad


@pytest.mark.parametrize("field,value", [
    ("f_e_d_W", (float("nan"), 0.0, 0.0)),
    ("p_o_W", (0.0, float("inf"), 0.0)),
    ("yaw_d_rad", float("-inf")),
])  # fmt: skip
def test_encode_refuses_non_finite_setpoints(field: str, value: object) -> None:
    sp = msgspec.structs.replace(_examples()[2], **{field: value})
    with pytest.raises(bm.MessageError, match="non-finite"):
        bm.encode(sp)


def test_encode_refuses_non_finite_torque_and_bad_quaternion() -> None:
    with pytest.raises(bm.MessageError):
        bm.encode(bm.ArmCommand(t_ns=1, vehicle=0, joint_torque_Nm=(1.0, float("nan"))))
    with pytest.raises(bm.MessageError, match="unit quaternion"):
        bm.encode(msgspec.structs.replace(_examples()[0], q_W_O=(0.9, 0.0, 0.0, 0.0)))


@pytest.mark.parametrize("raw", [
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":[1e400,0.0]}',  # overflows to inf
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":[null,0.0]}',  # what a NaN becomes in JSON
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":[NaN,0.0]}',  # not JSON
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":["1.0",0.0]}',  # wrong type
    b'{"t_ns":"1","vehicle":0,"joint_torque_Nm":[1.0,0.0]}',
    b'{"vehicle":0,"joint_torque_Nm":[1.0,0.0]}',  # no timestamp
    b'{"v":2,"t_ns":1,"vehicle":0,"joint_torque_Nm":[1.0,0.0]}',  # unknown version
    b'{"t_ns":-5,"vehicle":0,"joint_torque_Nm":[1.0,0.0]}',
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":[1.0,0.0],"extra":1}',
    b'{"t_ns":1,"vehicle":0,"joint_torque_Nm":[1.0',  # truncated
])  # fmt: skip
def test_decode_rejects_what_must_not_reach_an_actuator(raw: bytes) -> None:
    with pytest.raises(bm.MessageError):
        bm.decode(raw, bm.ArmCommand)


def test_decode_rejects_wrong_vector_length() -> None:
    raw = json.loads(bm.encode(_examples()[2]))
    raw["f_e_d_W"] = [1.0, 2.0]
    with pytest.raises(bm.MessageError):
        bm.decode(json.dumps(raw).encode(), bm.VehicleSetpoint)


def test_keys_layout_and_parse() -> None:
    k = TeamKeys("transport")
    assert k.setpoint(2) == "qmhil/transport/vehicle/2/setpoint"
    assert k.arm_command(0) == "qmhil/transport/vehicle/0/arm/command"
    assert k.alive("agent", 1) == "qmhil/transport/alive/agent/1"
    info = k.parse(k.arm_state(1))
    assert info is not None and (info.kind, info.vehicle, info.topic) == ("vehicle/arm/state", 1, "vehicle/1/arm/state")
    info = k.parse(k.allocation())
    assert info is not None and info.kind == "supervisor/allocation" and info.vehicle is None
    for key in (k.setpoint(0), k.status(0), k.ft(0), k.arm_state(0), k.arm_command(0), k.object_state(),
                k.object_reference(), k.allocation(), k.plant_truth()):
        info = k.parse(key)
        assert info is not None and info.kind in bm.MESSAGE_TYPES
    assert k.parse(k.alive("plant")) is None
    assert k.parse_alive(k.alive("agent", 3)) == ("agent", 3)
    with pytest.raises(ValueError):
        TeamKeys("a/b")
    with pytest.raises(ValueError):
        k.alive("intruder")


def test_params_and_timing_refuse_non_finite_values() -> None:
    with pytest.raises(bm.MessageError, match="non-finite"):
        bm.encode(bm.AutopilotParams(t_ns=1, vehicle=0, params={"COM_OF_LOSS_T": float("nan")}))
    with pytest.raises(bm.MessageError, match="non-finite"):
        bm.encode(bm.AgentStatus(t_ns=4, vehicle=0, control="active", link_state="x", mode="OFFBOARD", armed=True,
                                 offboard=True, link_healthy=True, f_hat_W=V, f_lpf_W=V, f_d_W=V, q_d_WB=Q,
                                 thrust_norm=0.5, sigma=0.1, omega_c=3.0, joint_torque_Nm=(),
                                 timing=bm.AgentTiming(compute_us=(1.0, float("inf")))))
