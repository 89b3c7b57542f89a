"""The typed scenario: TOML under ``configs/`` loaded into frozen dataclasses, validated with clear errors.

Every field carries its unit in its name or comment. A bad file raises :class:`ConfigError` whose message
names the file, the field path (``vehicles[1].base_mass_kg``) and what was expected; the CLI prints that
one line and exits 2.

Layout of a scenario file::

    name, duration_s, random_seed
    [team]            n_vehicles, name
    [vehicle_defaults] everything a vehicle has (mass, inertia, rotors, arm, ...)
    [[vehicles]]      one table per vehicle: name, grasp point/normal, plus any override of the defaults
    [object] [environment] [behavior] [allocation] [agent] [autopilot] [estimator] [rates] [noise]
    [[faults]]        timed events (e.g. add 0.2 kg to the object at t = 1 s)
    [network]         every endpoint (Zenoh, MAVLink ports)
    [security]        MAVLink signing, Zenoh authentication and access control (closed by default)
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

__all__ = [
    "ConfigError",
    "RotorConfig",
    "LinkConfig",
    "VehicleConfig",
    "ObjectConfig",
    "BlockConfig",
    "EnvironmentConfig",
    "TrajectoryConfig",
    "BehaviorConfig",
    "AllocationConfig",
    "AgentGains",
    "AutopilotConfig",
    "EstimatorConfig",
    "RatesConfig",
    "NoiseConfig",
    "FaultConfig",
    "NetworkConfig",
    "SecurityConfig",
    "TeamConfig",
    "Scenario",
    "load_scenario",
    "read_toml",
    "scenario_from_dict",
    "scenario_to_dict",
]


class ConfigError(ValueError):
    """A scenario file that cannot be used; the message is one line: ``file: field: problem``."""


# ---------------------------------------------------------------------------------------------- checks
def _positive(x: Any) -> bool:
    return bool(x > 0)


def _nonneg(x: Any) -> bool:
    return bool(x >= 0)


def _unit_interval(x: Any) -> bool:
    return bool(0 <= x < 1)


def _chk(default: Any, check: Callable[[Any], bool], expect: str, doc: str = "") -> Any:
    if isinstance(default, list | dict):
        raise TypeError("use a tuple default")
    return field(default=default, metadata={"check": check, "expect": expect, "doc": doc})


def _all_pos(v: Any) -> bool:
    return all(x > 0 for x in v)


def _len(n: int) -> Callable[[Any], bool]:
    return lambda v: len(v) == n


# ---------------------------------------------------------------------------------------------- vehicles
@dataclass(frozen=True)
class RotorConfig:
    layout: Literal["quad_x"] = "quad_x"
    arm_length_m: float = _chk(0.25, _positive, "a positive number")
    max_thrust_per_rotor_N: float = _chk(12.0, _positive, "a positive number")
    thrust_curve_quadratic_frac: float = _chk(0.7, lambda x: 0 <= x <= 1, "a number in [0, 1]")
    yaw_moment_coeff_m: float = _chk(0.016, _nonneg, "a non-negative number")  # yaw torque per newton
    motor_time_constant_s: float = _chk(0.02, _positive, "a positive number")


@dataclass(frozen=True)
class LinkConfig:
    """One revolute arm joint (about body y at zero base attitude) and the cylinder link after it."""

    mass_kg: float = _chk(0.5, _positive, "a positive number")
    length_m: float = _chk(0.4, _positive, "a positive number")
    radius_m: float = _chk(0.02, _positive, "a positive number")
    lower_rad: float = -3.0
    upper_rad: float = 3.0
    torque_limit_Nm: float = _chk(20.0, _positive, "a positive number")
    viscous_friction_Nms: float = _chk(0.0, _nonneg, "a non-negative number")
    initial_rad: float = 0.0


@dataclass(frozen=True)
class VehicleConfig:
    name: str = "qm"
    base_mass_kg: float = _chk(2.0, _positive, "a positive number")
    base_inertia_kgm2: tuple[float, float, float] = _chk(
        (0.02, 0.02, 0.04), lambda v: len(v) == 3 and _all_pos(v), "three positive numbers"
    )
    rotors: RotorConfig = field(default_factory=RotorConfig)
    arm_mount_B_m: tuple[float, float, float] = _chk((0.0, 0.0, 0.08), _len(3), "three numbers")
    links: tuple[LinkConfig, ...] = _chk(
        (LinkConfig(mass_kg=0.5, length_m=0.4), LinkConfig(mass_kg=0.4, length_m=0.3)),
        lambda v: len(v) >= 1,
        "at least one link",
    )
    # grasp: contact point and inward normal in the object frame
    grasp_point_O_m: tuple[float, float, float] = _chk((0.1, 0.0, 0.0), _len(3), "three numbers")
    grasp_normal_O: tuple[float, float, float] = _chk(
        (-1.0, 0.0, 0.0), lambda v: len(v) == 3 and sum(x * x for x in v) > 0, "a non-zero 3-vector"
    )
    # horizontal distance from the base centre to the grasp point at the start, and base height above it
    standoff_m: float = _chk(0.5, _positive, "a positive number")
    base_above_grasp_m: float = _chk(0.25, _nonneg, "a non-negative number")
    # inertia error of the agent's model relative to the plant (paper: +20%)
    controller_inertia_scale: float = _chk(1.0, _positive, "a positive number")
    # ground contact (plant): four landing-gear feet this far below the base origin (FRD +z), under the rotor
    # arms at half their length; with the rotor hubs and the arm's joints and tip they touch the ground
    landing_gear_height_m: float = _chk(0.15, _nonneg, "a non-negative number")
    # a touchdown faster than this (normal speed of the first contact point) is a crash, else a landing: above
    # PX4's land speeds (MPC_LAND_SPEED 0.7 m/s) with margin, below what a landing gear is built to absorb
    crash_speed_m_s: float = _chk(1.0, _positive, "a positive number")


# ---------------------------------------------------------------------------------------------- object, world
@dataclass(frozen=True)
class ObjectConfig:
    mass_kg: float = _chk(0.4, _positive, "a positive number")
    shape: Literal["sphere", "box"] = "sphere"
    size_m: tuple[float, float, float] = _chk((0.1, 0.1, 0.1), lambda v: len(v) == 3 and _all_pos(v),
                                              "three positive numbers (sphere: radius first)")
    inertia_kgm2: tuple[float, float, float] | None = None  # default: from shape and mass
    initial_position_W_m: tuple[float, float, float] = _chk((0.0, 0.0, -1.0), _len(3), "three numbers")
    contact_stiffness_N_per_m: float = _chk(200.0, _positive, "a positive number")
    contact_damping_Ns_per_m: float = _chk(2.0, _nonneg, "a non-negative number")
    mu: float = _chk(0.8, _positive, "a positive number (friction coefficient)")


@dataclass(frozen=True)
class BlockConfig:
    """An axis-aligned box in the world that the object can touch (the paper's 'black object')."""

    center_W_m: tuple[float, float, float] = _chk((0.0, 0.5, -1.0), _len(3), "three numbers")
    half_extents_m: tuple[float, float, float] = _chk((0.2, 0.1, 0.3), lambda v: len(v) == 3 and _all_pos(v),
                                                      "three positive numbers")
    stiffness_N_per_m: float = _chk(2000.0, _positive, "a positive number")
    damping_Ns_per_m: float = _chk(20.0, _nonneg, "a non-negative number")
    mu: float = _chk(0.3, _nonneg, "a non-negative number")


@dataclass(frozen=True)
class EnvironmentConfig:
    ground: bool = True
    ground_z_m: float = 0.0
    ground_stiffness_N_per_m: float = _chk(5000.0, _positive, "a positive number")
    ground_damping_Ns_per_m: float = _chk(100.0, _nonneg, "a non-negative number")
    ground_mu: float = _chk(0.6, _nonneg, "a non-negative number")
    blocks: tuple[BlockConfig, ...] = ()


# ---------------------------------------------------------------------------------------------- control
@dataclass(frozen=True)
class TrajectoryConfig:
    kind: Literal["hold", "line", "circle", "waypoints"] = "hold"
    start_s: float = _chk(0.0, _nonneg, "a non-negative number")
    duration_s: float = _chk(5.0, _positive, "a positive number")
    target_W_m: tuple[float, float, float] | None = None  # line end; hold: None = initial position
    radius_m: float = _chk(0.3, _positive, "a positive number")
    period_s: float = _chk(12.0, _positive, "a positive number")
    plane: Literal["xy", "xz", "yz"] = "xy"
    ramp_s: float = _chk(2.0, _nonneg, "a non-negative number")
    # waypoints: [[t_s, x, y, z], ...] relative to the initial object position
    waypoints: tuple[tuple[float, float, float, float], ...] = ()


@dataclass(frozen=True)
class BehaviorConfig:
    mode: Literal["impedance", "transport", "adaptive"] = "transport"
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    stiffness_N_per_m: tuple[float, float, float] = _chk((20.0, 20.0, 20.0), _all_pos, "positive numbers")
    damping_Ns_per_m: tuple[float, float, float] = _chk((8.0, 8.0, 8.0), _all_pos, "positive numbers")
    alpha: float = 0.0  # scaling of the measured external force (0 = transport)
    rot_damping_Nms: float = _chk(0.02, _nonneg, "a non-negative number")
    rot_stiffness_Nm: float = _chk(0.05, _nonneg, "a non-negative number")
    adapt: bool = True  # mass adaptation on (mode "adaptive")
    adapt_gain: float = _chk(2.0, _nonneg, "a non-negative number")
    adapt_lambda: float = _chk(2.0, _positive, "a positive number")
    adapt_mass_min_kg: float = _chk(0.05, _positive, "a positive number")
    adapt_mass_max_kg: float = _chk(3.0, _positive, "a positive number")
    nominal_object_mass_kg: float | None = None  # the controller's belief; default the configured mass


@dataclass(frozen=True)
class AllocationConfig:
    method: Literal["osqp", "clarabel"] = "osqp"
    alpha_s: float = _chk(1.0, _positive, "a positive number")
    alpha_n: float = _chk(0.2, _positive, "a positive number")
    slip_margin: float = _chk(0.3, _unit_interval, "a number in [0, 1)")
    pyramid_facets: int = _chk(8, lambda k: k >= 4, "an integer ≥ 4")
    fn_min_N: float = _chk(1.0, _nonneg, "a non-negative number")
    fn_max_N: float = _chk(30.0, _positive, "a positive number")
    # ours: the yaw of the grasp geometry (contact points and normals) the allocation and the agents' setpoints
    # use: the reference's ("reference") or the measured object's ("measured", the paper's). With "measured"
    # every desired force turns with the object's yaw while the agents hold their end-effectors at the
    # reference contact points, a torque along the turn (negative yaw stiffness ≈ Σ f_n r, see nodes/supervisor)
    contact_yaw: Literal["reference", "measured"] = "reference"


@dataclass(frozen=True)
class AgentGains:
    k1_m_per_Ns: float = _chk(0.01, _positive, "a positive number")  # admittance P
    k2_m_per_Ns2: float = _chk(0.04, _nonneg, "a non-negative number")  # admittance I
    beta_per_s: float = _chk(6.0, _positive, "a positive number")
    gamma_m_per_Ns2: float = _chk(3.0, _nonneg, "a non-negative number")
    epsilon_per_s: float = _chk(0.5, _nonneg, "a non-negative number")
    position_gain_per_s2: float = _chk(9.0, _nonneg, "a non-negative number")  # ours, on e_p
    omega_c_min_rad_s: float = _chk(1.0, _positive, "a positive number")
    omega_c_max_rad_s: float = _chk(10.0, _positive, "a positive number")
    posture_stiffness: float = _chk(4.0, _nonneg, "a non-negative number")
    posture_damping: float = _chk(4.0, _nonneg, "a non-negative number")
    max_tilt_rad: float = _chk(0.5, _positive, "a positive number")
    fdot_filter_hz: float = _chk(5.0, _positive, "a positive number")
    tangent_anchor_max_m: float = _chk(0.25, _positive, "a positive number")  # ours, see nodes/supervisor
    tangent_hold_per_s: float = _chk(0.5, _nonneg, "a non-negative number")  # ours; 0 = pure admittance (12)
    # ours: in directions the arm's joints cannot move the end-effector, feed back p_L + nominal offset
    # instead of the measured end-effector (see control/qm_force.py); false = the paper's e_p everywhere
    centroid_feedback_unactuated: bool = True
    # ours: base-yaw offset letting the end-effector yield along its arm's unactuated direction
    # (δψ = k·e_u / lever, see control/qm_force.py); 0 = yaw held at the supervisor's yaw_d
    yaw_tangent_gain: float = _chk(0.0, _nonneg, "a non-negative number")
    yaw_tangent_max_rad: float = _chk(0.2, _positive, "a positive number")


@dataclass(frozen=True)
class AutopilotConfig:
    attitude_p: tuple[float, float, float] = _chk((6.0, 6.0, 3.0), _all_pos, "positive numbers")
    rate_p: tuple[float, float, float] = _chk((20.0, 20.0, 8.0), _all_pos, "positive numbers")
    rate_i: tuple[float, float, float] = (5.0, 5.0, 1.0)
    rate_d: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_rate_rad_s: tuple[float, float, float] = _chk((3.0, 3.0, 1.5), _all_pos, "positive numbers")
    com_of_loss_t_s: float = _chk(1.0, _positive, "a positive number")
    com_obl_rc_act: int = _chk(5, lambda x: 0 <= x <= 7, "an integer 0..7 (PX4 COM_OBL_RC_ACT)")


@dataclass(frozen=True)
class EstimatorConfig:
    kind: Literal["kf", "lpf"] = "kf"
    lpf_T_s: float = _chk(0.5, _positive, "a positive number")
    kf_process_noise: float = _chk(50.0, _positive, "a positive number")
    kf_ft_variance_N2: float = _chk(0.04, _positive, "a positive number")
    use_model_residual: bool = False


@dataclass(frozen=True)
class RatesConfig:
    supervisor_hz: float = _chk(100.0, _positive, "a positive number")
    agent_hz: float = _chk(200.0, _positive, "a positive number")
    autopilot_hz: float = _chk(250.0, _positive, "a positive number")
    plant_hz: float = _chk(1000.0, _positive, "a positive number")


@dataclass(frozen=True)
class NoiseConfig:
    ft_std_N: float = _chk(0.2, _nonneg, "a non-negative number")
    gyro_std_rad_s: float = _chk(0.002, _nonneg, "a non-negative number")
    accel_std_m_s2: float = _chk(0.02, _nonneg, "a non-negative number")
    position_std_m: float = _chk(0.0005, _nonneg, "a non-negative number")
    attitude_std_rad: float = _chk(0.0005, _nonneg, "a non-negative number")
    joint_std_rad: float = _chk(0.0002, _nonneg, "a non-negative number")


@dataclass(frozen=True)
class FaultConfig:
    t_s: float = _chk(1.0, _nonneg, "a non-negative number")
    kind: Literal["add_mass"] = "add_mass"
    mass_kg: float = _chk(0.2, _positive, "a positive number")


@dataclass(frozen=True)
class NetworkConfig:
    zenoh_router_endpoint: str = "tcp/127.0.0.1:7447"
    zenoh_mode: Literal["peer", "client"] = "client"
    mavlink_agent_port_base: int = 14540
    mavlink_autopilot_port_base: int = 14580
    mavlink_gcs_port: int = 14550
    simulator_port_base: int = 4560
    host: str = "127.0.0.1"


@dataclass(frozen=True)
class SecurityConfig:
    """Closed by default (docs/security.md). The keys come from ``qmhil keys init`` (``qmhil sitl`` makes them on
    first use)."""

    signing: bool = True
    """MAVLink 2 signing on every agent ↔ autopilot link (the vehicle's key; PX4's unsigned allow-list)."""
    keys_dir: str = ""
    """Directory of the team's keys; "" = ``$QMHIL_KEYS_DIR``, else ``~/.config/qmhil/keys/<team>``."""
    zenoh_auth: bool = True
    """Zenoh user/password authentication at the router and its access control per role and key expression
    (every process a client of the router)."""
    allow_unsigned_gcs_readonly: bool = True
    """The autopilots' GCS link takes unsigned read-only traffic (parameter and message requests); arming,
    disarming, mode changes and parameter writes need a signature there too. False: PX4's policy on every link."""


@dataclass(frozen=True)
class TeamConfig:
    name: str = "team"
    n_vehicles: int = _chk(3, lambda n: n >= 2, "an integer ≥ 2")


@dataclass(frozen=True)
class Scenario:
    name: str = "scenario"
    duration_s: float = _chk(10.0, _positive, "a positive number")
    random_seed: int = 0
    team: TeamConfig = field(default_factory=TeamConfig)
    vehicles: tuple[VehicleConfig, ...] = ()
    object: ObjectConfig = field(default_factory=ObjectConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    allocation: AllocationConfig = field(default_factory=AllocationConfig)
    agent: AgentGains = field(default_factory=AgentGains)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    faults: tuple[FaultConfig, ...] = ()
    network: NetworkConfig = field(default_factory=NetworkConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    source: str = ""  # the file it came from (filled by the loader)


# ---------------------------------------------------------------------------------------------- loading
def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario TOML file. ``overrides`` maps dotted paths to values (CLI flags)."""
    p = Path(path)
    raw = read_toml(p)
    for key, value in (overrides or {}).items():
        _set_dotted(raw, key, value)
    return scenario_from_dict(raw, source=str(p))


def read_toml(p: Path, where: str | None = None, error: type[Exception] = ConfigError) -> dict[str, Any]:
    """The TOML file ``p`` as a dict; a missing, unreadable or invalid file raises ``error`` with one line that
    starts with ``where`` (default: the path)."""
    where = str(p) if where is None else where
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{where}: file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{where}: not valid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{where}: cannot read: {e}") from None


def scenario_from_dict(raw: Mapping[str, Any], source: str = "<dict>", *, derive_gains: bool = True) -> Scenario:
    """Build and validate a scenario; unless ``derive_gains`` is false, every gain the dict does not set is
    derived from the physics (:func:`qmhil.control.derived.derive`)."""
    raw = dict(raw)
    defaults = raw.pop("vehicle_defaults", {})
    vehicles_raw = raw.pop("vehicles", [])
    if not isinstance(defaults, dict):
        raise ConfigError(f"{source}: vehicle_defaults: expected a table")
    if not isinstance(vehicles_raw, list):
        raise ConfigError(f"{source}: vehicles: expected an array of tables [[vehicles]]")
    merged = []
    for i, v in enumerate(vehicles_raw):
        if not isinstance(v, dict):
            raise ConfigError(f"{source}: vehicles[{i}]: expected a table")
        merged.append(_deep_merge(defaults, v))
    raw["vehicles"] = merged
    sc = _build(Scenario, raw, source, "")
    n = sc.team.n_vehicles
    if len(sc.vehicles) != n:
        raise ConfigError(
            f"{source}: vehicles: expected {n} vehicle tables (team.n_vehicles = {n}), got {len(sc.vehicles)}"
        )
    names = [v.name for v in sc.vehicles]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: vehicles: vehicle names must be unique, got {names}")
    b = sc.behavior
    if b.adapt_mass_min_kg >= b.adapt_mass_max_kg:
        raise ConfigError(f"{source}: behavior.adapt_mass_min_kg: expected less than adapt_mass_max_kg")
    if sc.agent.omega_c_min_rad_s > sc.agent.omega_c_max_rad_s:
        raise ConfigError(f"{source}: agent.omega_c_min_rad_s: expected ≤ agent.omega_c_max_rad_s")
    for i, f in enumerate(sc.faults):
        if f.t_s > sc.duration_s:
            raise ConfigError(f"{source}: faults[{i}].t_s: expected ≤ duration_s ({sc.duration_s})")
    if sc.security.zenoh_auth and sc.network.zenoh_mode == "peer":
        raise ConfigError(f"{source}: network.zenoh_mode: 'peer' with security.zenoh_auth = true: peers' direct links "
                          "bypass the router's authentication and access control (use 'client', or set "
                          "security.zenoh_auth = false)")
    sc = dataclasses.replace(sc, source=source)
    if derive_gains:
        from qmhil.control.derived import derive  # the gains follow from the physics (docs/control.md)

        sc = derive(sc, _dotted_keys(raw))
    return sc


def _dotted_keys(raw: Mapping[str, Any], prefix: str = "") -> set[str]:
    """Every leaf key of ``raw`` as a dotted path (tables of tables only; arrays are leaves)."""
    out: set[str] = set()
    for k, v in raw.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out |= _dotted_keys(v, path + ".")
        else:
            out.add(path)
    return out


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Plain-data form of a loaded scenario (for recordings and summaries)."""
    return _plain(dataclasses.asdict(sc))


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items() if v is not None}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


def _deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    d = raw
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        return "an array"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _convert(tp: Any, value: Any, source: str, path: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, source, path)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {path}: expected a table")
        return _build(tp, value, source, path)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{source}: {path}: expected {_describe(tp)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: {path}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: {path}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, source, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{source}: {path}: expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {path}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {path}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {path}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{source}: {path}: unsupported field type {tp}")


_HINTS: dict[type, dict[str, Any]] = {}


def _build(cls: type, raw: Mapping[str, Any], source: str, prefix: str) -> Any:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in fields or key == "source":
            known = ", ".join(k for k in fields if k != "source")
            raise ConfigError(f"{source}: {path}: unknown key (known keys here: {known})")
        f = fields[key]
        v = _convert(hints[key], value, source, path)
        check = f.metadata.get("check")
        if check is not None and v is not None and not check(v):
            raise ConfigError(f"{source}: {path}: expected {f.metadata['expect']}, got {value!r}")
        kwargs[key] = v
    return cls(**kwargs)
