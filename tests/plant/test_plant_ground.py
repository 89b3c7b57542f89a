"""The vehicles' ground contact: resting, landing, crashing; inputs saturated at the plant's boundary; no input
drives the state non-finite or through the ground."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from qmhil.config import load_scenario
from qmhil.model.rotors import thrust_to_command
from qmhil.plant import ContactState, Plant, PlantState, VehicleState, state_is_sane

TRANSPORT = "configs/transport.toml"
G = 9.81


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant(load_scenario(TRANSPORT))


def _free(pl: Plant, s: PlantState) -> tuple[ContactState, ...]:
    """The grasps released, their anchors far beyond any end-effector."""
    return tuple(ContactState(100.0 * veh.normal_O, False, False, np.zeros(3), 0.0, 0.0, 0.0) for veh in pl.vehicles)


def _placed(pl: Plant, z_lowest: float, *, v_down: float = 0.0, thrust_N: float = 0.0, on_ground: bool = False
            ) -> PlantState:
    """Every vehicle level, 2 m apart, at rest (or descending at ``v_down``), its lowest ground point at height
    ``z_lowest`` above the ground (the arm straight forward: the landing-gear feet are lowest), the grasps
    released; rotors at ``thrust_N`` each."""
    s = pl.initial_state()
    vehicles = []
    for i, (veh, vs) in enumerate(zip(pl.vehicles, s.vehicles, strict=True)):
        q = np.zeros_like(vs.q)
        q[0] = 2.0 * i
        q[2] = -z_lowest - veh.cfg.landing_gear_height_m
        v = np.zeros_like(vs.v)
        v[2] = v_down
        vehicles.append(VehicleState(q, v, np.full(4, thrust_N), np.zeros_like(vs.a), on_ground=on_ground))
    return dataclasses.replace(s, vehicles=tuple(vehicles), contacts=_free(pl, s))


def _run(pl: Plant, s: PlantState, seconds: float, motor: np.ndarray | float = 0.0,
         torque: np.ndarray | float = 0.0) -> tuple[PlantState, list[PlantState]]:
    n, m = len(pl.vehicles), pl._lay.max_arm
    u = np.broadcast_to(np.asarray(motor, float), (n, 4)).copy()
    tau = np.broadcast_to(np.asarray(torque, float), (n, m)).copy()
    states = []
    for _ in range(round(seconds / pl.dt_s)):
        s = pl.step(s, u, tau)
        states.append(s)
    return s, states


def _lowest(pl: Plant, s: PlantState) -> float:
    """The largest depth (m) of any vehicle's ground point below the ground (negative: all clear)."""
    z0 = pl.sc.environment.ground_z_m
    return max(float(p[:, 2].max()) - z0 for p in pl.ground_points_W(s))


@pytest.mark.parametrize("idle", [0.0, 0.05])
def test_a_vehicle_resting_on_the_ground_with_motors_idle_sits_still(plant: Plant, idle: float) -> None:
    """On its four feet, arm unpowered (it folds onto the ground), motors off or at an armed idle: after
    settling, nothing moves (< 1 mm over 2 s), it stays on the ground, and nothing was counted."""
    s = _placed(plant, 0.0, on_ground=True)
    s, _ = _run(plant, s, 3.0, idle)  # the arm falls and comes to rest on the ground
    p0 = [v.q.copy() for v in s.vehicles]
    s, states = _run(plant, s, 2.0, idle)
    for v, q0 in zip(s.vehicles, p0, strict=True):
        assert v.on_ground and v.crashes == 0 and v.touchdowns == 0
        assert np.abs(v.q[:3] - q0[:3]).max() < 1e-3 and np.abs(v.q[3:] - q0[3:]).max() < 1e-3
        assert np.abs(v.v).max() < 1e-3
    assert all(st.ground_changes == 0 for st in states)
    sink = -_lowest(plant, s)
    assert -0.01 < sink < 0.0  # the feet press a few mm into the ground under the vehicle's weight
    assert s.inputs_saturated == s.inputs_nonfinite == 0


def test_a_vehicle_dropped_from_2_m_with_motors_off_crashes_at_the_free_fall_speed(plant: Plant) -> None:
    h = 2.0
    s = _placed(plant, h)
    s, states = _run(plant, s, 2.0)
    expected = math.sqrt(2 * G * h)  # 6.26 m/s
    for i, v in enumerate(s.vehicles):
        assert v.crashes >= 1, f"vehicle {i}"
        first = next(st for st in states if st.vehicles[i].crashes)
        assert first.vehicles[i].impact_speed_m_s == pytest.approx(expected, rel=0.10)
        assert first.t_ns * 1e-9 == pytest.approx(math.sqrt(2 * h / G), abs=0.002)
        assert v.max_impact_speed_m_s == pytest.approx(expected, rel=0.10)
        flags = [False] + [st.vehicles[i].on_ground for st in states]
        touchdowns = sum(1 for a, b in zip(flags, flags[1:], strict=False) if b and not a)
        assert v.on_ground and v.crashes + v.touchdowns == touchdowns  # a bounce may land again, gently
    assert max(_lowest(plant, st) for st in states[::5]) < 0.06  # the impact sinks the feet a few cm, no more
    assert state_is_sane(s) and max(np.abs(v.v).max() for v in s.vehicles) < 0.05  # at rest again


def test_a_gentle_touchdown_is_a_landing_not_a_crash(plant: Plant) -> None:
    """Descending at 0.5 m/s (PX4's land speed) on hover thrust, 5 mm above the ground: a touchdown at ~0.5 m/s
    (the unpowered arm starting to swing down slows the base a little), no crash."""
    veh = plant.vehicles[0]
    hover = veh.qm.mass_kg * G / 4
    s = _placed(plant, 0.005, v_down=0.5, thrust_N=hover)
    u = float(thrust_to_command(hover, veh.rotors))
    s, _ = _run(plant, s, 0.5, u)
    for v in s.vehicles:
        assert (v.crashes, v.touchdowns) == (0, 1) and v.on_ground
        assert v.impact_speed_m_s == pytest.approx(0.5, abs=0.05)


def test_inputs_beyond_their_range_are_saturated_and_counted(plant: Plant) -> None:
    s = plant.initial_state()
    n = len(plant.vehicles)
    lim = plant.vehicles[0].cfg.links[0].torque_limit_Nm
    motor = np.full((n, 4), 0.5)
    motor[0] = [1.2, -0.1, math.nan, 0.7]
    motor[1, 3] = math.inf
    torque = np.zeros((n, 2))
    torque[0] = [3 * lim, -math.inf]
    torque[2, 1] = -2 * lim
    out = plant.step(s, motor, torque)
    assert (out.inputs_saturated, out.inputs_nonfinite) == (4, 3)
    clean_u, clean_tau = motor.copy(), torque.copy()
    clean_u[0] = [1.0, 0.0, 0.0, 0.7]
    clean_u[1, 3] = 0.0
    clean_tau[0] = [lim, 0.0]
    clean_tau[2, 1] = -lim
    ref = plant.step(s, clean_u, clean_tau)  # exactly what the hardware would have done with them
    for a, b in zip(out.vehicles, ref.vehicles, strict=True):
        np.testing.assert_array_equal(a.q_plant, b.q_plant)
        np.testing.assert_array_equal(a.v, b.v)
    assert (ref.inputs_saturated, ref.inputs_nonfinite) == (0, 0)
    out2 = plant.step(out, motor, torque)  # counters accumulate
    assert (out2.inputs_saturated, out2.inputs_nonfinite) == (8, 6)


@pytest.mark.parametrize("seed", range(6))
def test_wild_inputs_never_blow_up_the_state_nor_sink_a_vehicle_into_the_ground(plant: Plant, seed: int) -> None:
    """Property: bounded-but-wild controller outputs — motor commands in [−0.5, 1.5] and joint torques up to
    three times their limits, held for random 10-300 ms, with NaN and ±inf sprinkled in, plus one vehicle
    held at full differential thrust so it tumbles through the ZYX chart's pitch singularity — for 4 s from the
    team's grasping hover: the state stays finite and bounded, and no contact point sinks more than 15 cm."""
    rng = np.random.default_rng(seed)
    n, m = len(plant.vehicles), plant._lay.max_arm
    lim = np.array([[lk.torque_limit_Nm for lk in veh.cfg.links] for veh in plant.vehicles])
    s = plant.initial_state()
    u = np.full((n, 4), 0.5)
    tau = np.zeros((n, m))
    hold = np.zeros(n, dtype=int)
    worst_sink, pitch_max, speed_max = -math.inf, 0.0, 0.0
    for k in range(4000):
        for i in range(n):
            if hold[i] == 0:
                hold[i] = rng.integers(10, 300)
                u[i] = rng.uniform(-0.5, 1.5, 4)
                tau[i] = rng.uniform(-3, 3, m) * lim[i]
                if rng.random() < 0.2:
                    u[i, rng.integers(4)] = rng.choice([math.nan, math.inf, -math.inf])
                if rng.random() < 0.2:
                    tau[i, rng.integers(m)] = rng.choice([math.nan, math.inf, -math.inf])
            hold[i] -= 1
        u[0] = [1.0, 0.0, 1.0, 0.0] if k < 1500 else u[0]  # the front rotors only: a pitch flip, spinning up
        s = plant.step(s, u, tau)
        pitch_max = max(pitch_max, abs(float(s.vehicles[0].q[4])))
        if k % 10 == 0:
            assert state_is_sane(s), f"step {k}"
            worst_sink = max(worst_sink, _lowest(plant, s))
            speed_max = max(speed_max, max(float(np.abs(v.v[:3]).max()) for v in s.vehicles))
    assert state_is_sane(s)
    # a penalty contact: a point striking at v sinks about v·√(m_eff/k), ~10 cm at the 20 m/s a flailing arm's
    # tip reaches here (the vehicles themselves stay below 10 m/s)
    assert worst_sink < 0.15
    assert pitch_max > 1.5  # through ±90° of pitch (sampled at 1 kHz), where the ZYX chart is singular
    assert speed_max < 100.0
    assert s.inputs_saturated > 0 and s.inputs_nonfinite > 0
