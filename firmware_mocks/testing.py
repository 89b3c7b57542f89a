"""Test helpers for the mocks: a minimal rigid-body quadrotor and a scripted MAVLink peer.

Not the project's plant (``qmhil.plant``): just enough physics to close the loop around a mock
autopilot in unit tests — rigid body, first-order motors, a flat ground at z = 0 (NED).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from firmware_mocks.core import quat
from firmware_mocks.core.mixer import RotorGeometry, command_to_thrust, quad_x
from firmware_mocks.px4 import Px4Mock, VehicleEstimate
from qmhil.link.codec import MavCodec, SigningConfig

__all__ = ["MavPeer", "Px4Bench", "RigidBodyQuad"]

Vec = NDArray[np.float64]
_G = np.array([0.0, 0.0, 9.81])
_EARTH_R = 6_378_137.0


@dataclass
class RigidBodyQuad:
    mass_kg: float = 2.0
    inertia: Vec = field(default_factory=lambda: np.diag([0.03, 0.03, 0.05]))
    geometry: RotorGeometry = field(default_factory=lambda: quad_x(0.25, 15.0, 0.016, 0.3))
    motor_tau_s: float = 0.02
    p_W: Vec = field(default_factory=lambda: np.zeros(3))
    v_W: Vec = field(default_factory=lambda: np.zeros(3))
    q_WB: Vec = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_B: Vec = field(default_factory=lambda: np.zeros(3))
    thrust_N: Vec = field(default_factory=lambda: np.zeros(4))
    accel_B: Vec = field(default_factory=lambda: np.array([0.0, 0.0, -9.81]))
    disturbance_torque_B: Vec = field(default_factory=lambda: np.zeros(3))

    def step(self, motor_commands_u: Iterable[float], dt_s: float) -> None:
        u = np.clip(np.asarray(list(motor_commands_u), dtype=float)[: self.geometry.n_rotors], 0.0, 1.0)
        fmax = self.geometry.max_thrusts_N
        a = np.array([r.thrust_curve_quadratic_frac for r in self.geometry.rotors])
        target = command_to_thrust(u, fmax, a)
        self.thrust_N = self.thrust_N + (target - self.thrust_N) * min(1.0, dt_s / self.motor_tau_s)
        w = self.geometry.wrench(self.thrust_N)
        r = quat.to_rotation_matrix(self.q_WB)
        f_B = np.array([0.0, 0.0, -w[0]])
        a_W = _G + r @ f_B / self.mass_kg
        tau = w[1:] + self.disturbance_torque_B
        j = self.inertia
        self.omega_B = self.omega_B + dt_s * np.linalg.solve(j, tau - np.cross(self.omega_B, j @ self.omega_B))
        self.v_W = self.v_W + dt_s * a_W
        self.p_W = self.p_W + dt_s * self.v_W
        if self.p_W[2] >= 0.0 and self.v_W[2] >= 0.0:  # on the ground
            self.p_W[2] = 0.0
            self.v_W = np.zeros(3)
            self.omega_B = self.omega_B * 0.5
            a_W = np.zeros(3)
        angle = float(np.linalg.norm(self.omega_B)) * dt_s
        if angle > 0.0:
            self.q_WB = quat.normalize(quat.multiply(self.q_WB, quat.from_axis_angle(self.omega_B, angle)))
        self.accel_B = r.T @ (a_W - _G)

    def estimate(self, t_ns: int) -> VehicleEstimate:
        return VehicleEstimate(t_ns, self.q_WB.copy(), self.omega_B.copy(), self.p_W.copy(), self.v_W.copy(),
                               self.accel_B.copy())  # fmt: skip

    def hil_messages(
        self, mav: Any, t_ns: int, home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    ) -> list[Any]:
        """HIL_STATE_QUATERNION then HIL_SENSOR for this instant (as a simulator would send them)."""
        lat0, lon0, alt0 = home
        lat = lat0 + np.degrees(self.p_W[0] / _EARTH_R)
        lon = lon0 + np.degrees(self.p_W[1] / (_EARTH_R * np.cos(np.radians(lat0))))
        alt = alt0 - self.p_W[2]
        us = t_ns // 1000
        acc_mg = self.accel_B / 9.81 * 1000.0
        state = mav.hil_state_quaternion_encode(
            us, [float(x) for x in self.q_WB], *(float(x) for x in self.omega_B),
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            *(int(round(x * 100)) for x in self.v_W), 0, 0, *(int(round(x)) for x in acc_mg),
        )  # fmt: skip
        sensor = mav.hil_sensor_encode(
            us, *(float(x) for x in self.accel_B), *(float(x) for x in self.omega_B),
            0.21, 0.0, 0.43, 1013.0, 0.0, float(alt), 20.0, 0x1FFF, 0,
        )  # fmt: skip
        return [state, sensor]


class MavPeer:
    """A scripted MAVLink peer (GCS or companion) over a :class:`MavCodec`."""

    def __init__(self, sysid: int = 255, compid: int = 190, signing: SigningConfig | None = None) -> None:
        self.codec = MavCodec(sysid, compid, signing=signing)
        self.received: list[Any] = []

    @property
    def mav(self) -> Any:
        return self.codec.mav

    def encode(self, msg: Any, now_ns: int = 0) -> bytes:
        return self.codec.encode(msg, now_ns)

    def feed(self, datagrams: Iterable[bytes]) -> list[Any]:
        msgs: list[Any] = []
        for d in datagrams:
            msgs.extend(self.codec.decode_datagram(d))
        self.received.extend(msgs)
        return msgs

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]

    def acks(self, command: int | None = None) -> list[Any]:
        return [m for m in self.of_type("COMMAND_ACK") if command is None or m.command == command]

    def command_long(self, tsys: int, tcomp: int, command: int, *params: float, now_ns: int = 0) -> bytes:
        p = (list(params) + [0.0] * 7)[:7]
        return self.encode(self.mav.command_long_encode(tsys, tcomp, command, 0, *p), now_ns)

    def attitude_target(
        self,
        q: Iterable[float] = (1.0, 0.0, 0.0, 0.0),
        thrust: float = 0.5,
        type_mask: int = 7,
        rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
        target: tuple[int, int] = (1, 1),
        now_ns: int = 0,
    ) -> bytes:
        msg = self.mav.set_attitude_target_encode(
            now_ns // 1_000_000, target[0], target[1], type_mask, [float(x) for x in q], *rates, thrust
        )
        return self.encode(msg, now_ns)


class Px4Bench:
    """Drives a :class:`Px4Mock` in simulated time with a peer on one endpoint and an optional plant.

    ``advance(seconds)`` steps the clock by ``dt_s``; at each step it calls the callbacks whose
    period has elapsed, steps the plant (if any) with the mock's motor commands, ticks the mock with
    the plant's state (or a vehicle at rest at the origin) and feeds the mock's datagrams for the
    endpoint to the peer. Other endpoints' datagrams are kept in ``other``.
    """

    def __init__(self, mock: Px4Mock, peer: MavPeer | None = None, plant: RigidBodyQuad | None = None,
                 endpoint: str = "api") -> None:  # fmt: skip
        self.mock = mock
        self.peer = peer if peer is not None else MavPeer()
        self.plant = plant
        self.endpoint = endpoint
        self.t_ns = 0
        self.other: list[tuple[str, bytes]] = []
        self._callbacks: list[tuple[int, int, Callable[[Px4Bench], None]]] = []

    def every(self, period_s: float, fn: Callable[[Px4Bench], None]) -> None:
        self._callbacks.append((int(period_s * 1e9), self.t_ns, fn))

    def clear_callbacks(self) -> None:
        self._callbacks = []

    def deliver(self, datagram: bytes) -> None:
        self.mock.receive(datagram, self.t_ns, self.endpoint)
        self.flush()

    def estimate(self) -> VehicleEstimate:
        if self.plant is not None:
            return self.plant.estimate(self.t_ns)
        return VehicleEstimate(self.t_ns, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3))

    def flush(self) -> list[Any]:
        new: list[Any] = []
        for ep, d in self.mock.outbox():
            if ep == self.endpoint:
                new.extend(self.peer.feed([d]))
            else:
                self.other.append((ep, d))
        return new

    def advance(self, seconds: float, dt_s: float = 0.004) -> None:
        step = int(round(dt_s * 1e9))
        end = self.t_ns + int(round(seconds * 1e9))
        while self.t_ns < end:
            self.t_ns += step
            for i, (period, last, fn) in enumerate(self._callbacks):
                if self.t_ns - last >= period:
                    self._callbacks[i] = (period, self.t_ns, fn)
                    fn(self)
            if self.plant is not None:
                self.plant.step(self.mock.actuator_controls().motor_commands_u, dt_s)
            self.mock.tick(self.t_ns, self.estimate())
            self.flush()
