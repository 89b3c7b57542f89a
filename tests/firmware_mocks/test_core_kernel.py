"""The mock's one-call control step (firmware_mocks.core._kernel.control_step) composes the flight law as the pure
core's controller_step does (attitude or rate loop, rate PID with the previous step's saturation flag, the exact
allocation, or the hand-over to the Python mixer's priorities when a rotor would saturate). The laws themselves are
checked against their specification in test_core_attitude.py and test_core_mixer.py."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_mocks.core import _kernel as K
from firmware_mocks.core.controller import ControllerParams, ControllerState, controller_step
from firmware_mocks.core.mixer import mix, quad_x
from firmware_mocks.px4 import Px4Mock, Px4MockConfig


def _clip_u(u: np.ndarray) -> np.ndarray:
    return np.array([0.0 if x != x else (0.0 if x < 0.0 else (1.0 if x > 1.0 else x)) for x in u.tolist()])


@pytest.mark.parametrize(("curve", "airmode"), [(0.0, True), (0.3, False), (1.0, True)])
def test_kernel_matches_controller_step(curve: float, airmode: bool) -> None:
    rng = np.random.default_rng(int(curve * 10) + airmode)
    params = ControllerParams(geometry=quad_x(curve_frac=curve), allow_thrust_increase=airmode)
    mock = Px4Mock(Px4MockConfig(controller=params))  # its parameter vectors for the kernel
    mem = np.zeros(K.M_SIZE)
    state = ControllerState()
    seen = {"feasible": 0, "saturated": 0}
    for _ in range(600):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        if rng.random() < 0.02:
            q[rng.integers(4)] = np.nan
        omega = rng.normal(size=3) * rng.choice([0.05, 3.0])
        use_rate = bool(rng.random() < 0.3)
        if use_rate:
            target = rng.normal(size=4) * 5.0
        else:
            target = q + rng.normal(size=4) * rng.choice([0.003, 0.03, 1.0])
            target /= np.linalg.norm(target)
        yaw_ff = float(rng.normal()) if rng.random() < 0.5 else float("nan")
        thrust = float(rng.uniform(0.2, 0.7) if rng.random() < 0.8 else rng.uniform(-0.1, 1.1))
        if rng.random() < 0.02:
            thrust = float("nan")
        state, ref = controller_step(state, q, omega, thrust, params, 0.004, q_sp=None if use_rate else target,
                                     rate_sp_B=target[:3].copy() if use_rate else None, yaw_rate_ff=yaw_ff)
        out = np.zeros(K.out_size(4))
        status = K.control_step(q, omega, target, use_rate, yaw_ff, thrust, 0.004, mem, mock._prm, mock._mix_rows,
                                mock._mix_fmax, mock._mix_curve, out)
        if status == K.MIX_IN_PYTHON:  # as Px4Mock._control_step does
            _, commands, saturated = mix(float(out[K.O_THRUST_N]), out[K.O_TORQUE:K.O_TORQUE + 3].copy(),
                                         params.geometry, allow_thrust_increase=airmode)
            mem[K.M_SAT] = float(saturated)
            out[K.O_ROTORS + 4:K.O_ROTORS + 8] = commands
            K.clip_commands(out, 4)
        seen["saturated" if ref.saturated else "feasible"] += 1
        a = state.attitude
        expected = np.concatenate([ref.rate_sp_B, ref.torque_sp_B, [ref.thrust_sp_N], _clip_u(ref.motor_commands_u),
                                   a.integrator, a.omega_prev_B, a.omega_dot_filt_B,
                                   [float(a.initialized), float(state.saturated)]])
        got = np.concatenate([out[:K.O_ROTORS], out[K.O_ROTORS + 8:], mem])
        np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-13)
    assert seen["feasible"] > 50 and seen["saturated"] > 50
