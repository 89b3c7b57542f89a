"""The agent's input gate (qmhil/nodes/gate.py): each rejection reason, the hold, and its hook in AgentLogic."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from qmhil.behavior.trajectory import max_reference_acceleration
from qmhil.config import load_scenario
from qmhil.control.qm_force import Telemetry
from qmhil.nodes.agent import AgentLogic
from qmhil.nodes.gate import REASONS, GateParams, SetpointGate
from qmhil.nodes.supervisor import ObjectEstimate, SupervisorLogic, VehicleCommand

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
MS = 1_000_000
P = GateParams(f_max_N=20.0, df_max_N=4.0, contact_max_m=0.3, ttl_ns=100 * MS)
P_E = np.array([1.0, 0.0, -1.0])


def _cmd(f=(0.0, 0.0, 2.0), p_o=(1.01, 0.0, -1.0), t_ns: int | None = 0, seq: int | None = 0,
         yaw: float = 0.0) -> VehicleCommand:
    z = np.zeros(3)
    return VehicleCommand(np.array(f, float), np.array(p_o, float), z, z, yaw, np.array([1.0, 0.0, 0.0]), z, z,
                          t_ns, seq)


def _gate_after_one() -> tuple[SetpointGate, object, VehicleCommand]:
    g = SetpointGate(P)
    first = _cmd(t_ns=50 * MS)
    st, use = g.step(g.init_state(), first, 50 * MS, P_E)
    assert use is first and st.accepted == 1
    return g, st, first


@pytest.mark.parametrize(("reason", "cmd", "now_ns"), [
    ("nonfinite", _cmd(f=(math.nan, 0.0, 2.0), t_ns=60 * MS, seq=1), 60 * MS),
    ("nonfinite", _cmd(yaw=math.inf, t_ns=60 * MS, seq=1), 60 * MS),
    ("stale", _cmd(t_ns=0, seq=1), 101 * MS),  # older than the TTL
    ("stale", _cmd(t_ns=250 * MS, seq=1), 60 * MS),  # from the future
    ("seq", _cmd(t_ns=60 * MS, seq=-1), 60 * MS),
    ("force", _cmd(f=(0.0, 0.0, 20.5), t_ns=60 * MS, seq=1), 60 * MS),
    ("jump", _cmd(f=(0.0, 4.1, 2.0), t_ns=60 * MS, seq=1), 60 * MS),
    ("contact", _cmd(p_o=(1.31, 0.0, -1.0), t_ns=60 * MS, seq=1), 60 * MS),
])
def test_each_rejection_is_counted_and_the_last_accepted_setpoint_held(reason: str, cmd: VehicleCommand,
                                                                        now_ns: int) -> None:
    g, st, first = _gate_after_one()
    st2, use = g.step(st, cmd, now_ns, P_E)  # type: ignore[arg-type]
    assert use is first  # held: still fresh at now_ns (≤ TTL after it)
    assert st2.counts() == {reason: 1} and st2.last_reason == reason and st2.accepted == 1
    assert st2.last is first and st2.last_seq == 0


def test_plausible_setpoints_pass_and_the_same_seq_twice_is_fine() -> None:
    g, st, _ = _gate_after_one()
    for k, f in enumerate(((0.0, 0.0, 2.5), (0.0, 3.0, 2.5), (0.0, 3.0, 2.5))):
        t = (k + 6) * 10 * MS
        cmd = _cmd(f=f, t_ns=t, seq=min(k + 1, 2))
        st, use = g.step(st, cmd, t, P_E)  # type: ignore[arg-type]
        assert use is cmd
    assert st.accepted == 4 and st.rejected_total == 0 and st.last_seq == 2  # type: ignore[attr-defined]


def test_jumps_are_measured_from_the_last_accepted_setpoint() -> None:
    """A stranger's 3x force stream interleaved with the supervisor's: every forged one is rejected, every
    genuine one accepted (the forged ones never become the reference)."""
    g, st, _ = _gate_after_one()
    for k in range(1, 20):
        t = 50 * MS + k * 10 * MS
        genuine = _cmd(f=(0.0, 0.0, 2.0 + 0.01 * k), t_ns=t, seq=k)
        forged = _cmd(f=(0.0, 0.0, 3 * (2.0 + 0.01 * k)), t_ns=t, seq=1000 + k)
        st, use = g.step(st, forged, t, P_E)  # type: ignore[arg-type]
        assert use is not forged
        st, use = g.step(st, genuine, t + 5 * MS, P_E)  # type: ignore[arg-type]
        assert use is genuine
    assert st.counts() == {"jump": 19}  # type: ignore[attr-defined]


def test_no_hold_once_the_last_accepted_is_stale_too() -> None:
    g, st, _ = _gate_after_one()
    st, use = g.step(st, _cmd(t_ns=0, seq=1), 200 * MS, P_E)  # type: ignore[arg-type]
    assert use is None and st.counts() == {"stale": 1}


def test_unstamped_commands_skip_staleness_and_seq() -> None:
    g = SetpointGate(P)
    st, use = g.step(g.init_state(), _cmd(t_ns=None, seq=None), 5_000 * MS, P_E)
    assert use is not None and st.last_t_ns == 5_000 * MS and st.last_seq is None
    st, use = g.step(st, _cmd(f=(0.0, 0.0, 30.0), t_ns=None, seq=None), 5_001 * MS, P_E)
    assert st.counts() == {"force": 1}


def test_init_state_starts_over_for_a_resynchronised_supervisor() -> None:
    g, st, _ = _gate_after_one()
    st, _ = g.step(st, _cmd(t_ns=60 * MS, seq=50), 60 * MS, P_E)  # type: ignore[arg-type]
    restarted = _cmd(t_ns=70 * MS, seq=0)  # a supervisor that came back: its seq restarts
    assert g.step(st, restarted, 70 * MS, P_E)[0].counts() == {"seq": 1}  # type: ignore[arg-type]
    assert g.step(g.init_state(), restarted, 70 * MS, P_E)[1] is restarted
    assert REASONS == ("nonfinite", "stale", "seq", "force", "jump", "contact")


def test_bounds_derived_from_the_transport_scenario() -> None:
    sc = load_scenario(CONFIGS / "transport.toml")
    p = GateParams.from_scenario(sc, 0)
    m_qm = 2.0 + 0.5 + 0.4
    assert p.f_max_N == pytest.approx(4 * 14.0 - m_qm * 9.81)
    a_max = max_reference_acceleration(sc)
    assert 0.2 < a_max < 0.5  # minimum-jerk legs: 0.5 m in 3 s, 1 m in 4 s
    assert p.df_max_N == pytest.approx(0.4 * (9.81 + a_max))
    assert p.contact_max_m == pytest.approx(3 * p.f_max_N / 400.0 + 0.2)
    assert p.ttl_ns == 100 * MS
    heavier = load_scenario(CONFIGS / "paper_fig5.toml")  # a mass is added during the run: counted in m_o
    assert GateParams.from_scenario(heavier, 0).df_max_N > heavier.object.mass_kg * 9.81


def _at_rest(sc, logic: AgentLogic, i: int) -> tuple[Telemetry, np.ndarray, VehicleCommand]:  # type: ignore[no-untyped-def]
    from qmhil.plant import Plant

    sup = SupervisorLogic(sc)
    o0 = ObjectEstimate(0, np.asarray(sc.object.initial_position_W_m, float), np.zeros(3),
                        np.array([1.0, 0, 0, 0]), np.zeros(3))
    _, cmds, _, _, _ = sup.step(sup.init_state(), 0.0, o0)
    plant = Plant(sc)
    ps = plant.initial_state(np.array([-c.f_e_d_W for c in cmds]))
    s = plant.sense(ps, np.random.default_rng(0))[0][i]
    tm = Telemetry(0, s.q_WB, s.omega_B, s.p_WB, s.v_WB, s.theta, s.theta_dot)
    return tm, s.ft_S, dataclasses.replace(cmds[i], t_ns=0, seq=0)


def test_agent_logic_acts_on_the_last_accepted_command_when_one_is_gated_out() -> None:
    sc = load_scenario(CONFIGS / "transport.toml")
    logic = AgentLogic(sc, 1)
    tm, ft, cmd = _at_rest(sc, logic, 1)
    st = logic.init_state(tm, cmd)
    st, out = logic.step(st, tm, ft, cmd)
    assert not out.held and st.gate.accepted == 1
    forged = dataclasses.replace(cmd, f_e_d_W=3 * cmd.f_e_d_W, seq=10**6)
    tm2 = dataclasses.replace(tm, t_ns=5 * MS)
    st_f, out_f = logic.step(st, tm2, ft, forged)
    st_g, out_g = logic.step(st, tm2, ft, dataclasses.replace(cmd, t_ns=5 * MS))
    assert st_f.gate.counts() == {"jump": 1} and not out_f.held
    np.testing.assert_allclose(out_f.q_d_WB, out_g.q_d_WB)  # the forged command changed nothing
    assert out_f.thrust_norm == pytest.approx(out_g.thrust_norm)
    far = dataclasses.replace(cmd, p_o_W=cmd.p_o_W + np.array([2.0, 0.0, 0.0]), t_ns=5 * MS, seq=1)
    assert logic.step(st, tm2, ft, far)[0].gate.counts() == {"contact": 1}
    stale = logic.step(st, dataclasses.replace(tm, t_ns=500 * MS), ft, cmd)
    assert stale[1].held and stale[0].gate.counts() == {"stale": 1}  # nothing fresh to hold: the output is held
