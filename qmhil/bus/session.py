"""Zenoh sessions for qmhil processes: config from the scenario, typed publishers with per-topic QoS,
latest-value subscribers with staleness, liveliness tokens and watchers, and the router.

Configuration (:class:`BusConfig`, from the scenario's ``[network]``): multicast scouting is always off;
clients and peers connect to ``zenoh_router_endpoint``; a router listens on it. Multi-host (agents on
companion computers): run ``qmhil router SCENARIO`` on the ground station with
``--set network.zenoh_router_endpoint="tcp/0.0.0.0:7447"``, and every other process with the router's
address, e.g. ``--set network.zenoh_router_endpoint="tcp/192.168.1.10:7447"`` (client mode). TLS,
user/password and ACLs are Zenoh's own config, loaded first from ``BusConfig.config_file`` (with
``security.zenoh_auth``, the role's file from ``qmhil keys init``: the router's authentication and access
control, or a client's user name and password; see :mod:`qmhil.security`) or else from the JSON5 file in
``ZENOH_CONFIG``; ours (mode, endpoints, scouting) are applied on top. Peers (``zenoh_mode = "peer"``,
what ``qmhil sitl`` runs its children as when ``security.zenoh_auth`` is off) also listen, on loopback
when the router's endpoint is a loopback one (else on every interface), on a port of the OS's choosing:
they find each other through the router (gossip over its links; multicast stays off) and then exchange
data on direct links (which bypass the router's authentication and access control: hence clients only
with ``security.zenoh_auth``).

QoS (:func:`qos_for`): control topics (object state, setpoints, F/T, arm state and commands) are
``express``, :attr:`zenoh.Priority.REAL_TIME`, :attr:`zenoh.CongestionControl.DROP`; status and
supervisor reports are DATA_HIGH/DATA, ground truth DATA_LOW; nothing ever blocks a publisher.

Staleness (:class:`Latest`): a subscriber keeps the newest valid message and :meth:`Latest.get` returns
it only while ``|now − t_ns| ≤ ttl`` on the shared clock (SITL: the plant's); a stale or invalid message
is never handed to the caller. TTLs default per kind (:data:`DEFAULT_TTL_S`).

:class:`Bus` opens nothing in its constructor; use it as a context manager.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Generic, Literal, TypeVar

import msgspec
import zenoh

from qmhil.bus.keys import TeamKeys
from qmhil.bus.messages import BusMessage, MessageError, decode, encode
from qmhil.config import Scenario

__all__ = [
    "DEFAULT_TTL_S",
    "Bus",
    "BusConfig",
    "Latest",
    "LivelinessWatch",
    "Qos",
    "TypedPublisher",
    "Wakeup",
    "qos_for",
    "zenoh_config",
]

M = TypeVar("M", bound=BusMessage)
Mode = Literal["peer", "client", "router"]

CONTROL_KINDS = frozenset(
    {"object/state", "vehicle/setpoint", "vehicle/ft", "vehicle/arm/state", "vehicle/arm/command"}
)

DEFAULT_TTL_S: dict[str, float] = {
    "object/state": 0.1,
    "object/reference": 0.5,
    "vehicle/setpoint": 0.1,
    "vehicle/status": 0.5,
    "vehicle/ft": 0.05,
    "vehicle/arm/state": 0.05,
    "vehicle/arm/command": 0.05,
    "supervisor/allocation": 0.5,
    "plant/truth": 1.0,
}
"""Age (shared clock) beyond which a message of each kind is stale, s."""


TX_QUEUE_BATCHES = {"real_time": 16, "interactive_high": 4, "data_high": 16, "data": 16, "data_low": 8}
"""Zenoh transmit queue sizes (batches, at most 16) per priority; Zenoh's defaults are 2 each."""
DROP_WAIT_US = 20_000
"""How long a full transmit queue may hold a DROP message before dropping it (Zenoh's default: 1 ms)."""


@dataclass(frozen=True)
class Qos:
    priority: zenoh.Priority
    congestion_control: zenoh.CongestionControl
    express: bool


def qos_for(kind: str) -> Qos:
    """Publisher QoS of a message kind (see the module docstring)."""
    drop = zenoh.CongestionControl.DROP
    if kind in CONTROL_KINDS:
        return Qos(zenoh.Priority.REAL_TIME, drop, True)
    if kind == "vehicle/status":
        return Qos(zenoh.Priority.DATA_HIGH, drop, False)
    if kind == "plant/truth":
        return Qos(zenoh.Priority.DATA_LOW, drop, False)
    return Qos(zenoh.Priority.DATA, drop, False)


@dataclass(frozen=True)
class BusConfig:
    team: str
    mode: Mode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    lease_ms: int | None = None
    """``transport/link/tx/lease``: how fast a silent (frozen) peer is declared gone; Zenoh's default 10 s."""
    use_env_config: bool = True
    """Start from the JSON5 file in ``ZENOH_CONFIG`` when set (TLS, auth, ACL) and ``config_file`` is not."""
    config_file: str | None = None
    """A JSON5 Zenoh config to start from (credentials, the router's authentication and access control)."""

    @classmethod
    def from_scenario(cls, sc: Scenario, *, mode: Mode | None = None, endpoint: str | None = None,
                      lease_ms: int | None = None, role: str | None = None, index: int = 0) -> BusConfig:
        """The session of process ``role`` (``index``: an agent's vehicle). With ``security.zenoh_auth``, its
        credentials (the router: authentication and access control) from the team's keys; a session without a
        role then has none (the router refuses it)."""
        from qmhil.security.setup import zenoh_config_file

        net = sc.network
        m: Mode = mode or net.zenoh_mode
        ep = endpoint or net.zenoh_router_endpoint
        who = "router" if m == "router" else role
        conf = zenoh_config_file(sc, who, index) if who is not None else None
        if m == "router":
            return cls(sc.team.name, "router", (), (ep,), lease_ms, config_file=conf)
        if m == "peer":  # peers reach each other directly (gossip through the router): listen where it is
            host = ep.partition("/")[2].rpartition(":")[0].strip("[]")
            local = host in ("127.0.0.1", "localhost", "::1")
            return cls(sc.team.name, m, (ep,), (f"tcp/{'127.0.0.1' if local else '0.0.0.0'}:0",), lease_ms,
                       config_file=conf)
        return cls(sc.team.name, m, (ep,), (), lease_ms, config_file=conf)


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """A :class:`zenoh.Config` for ``cfg``: explicit endpoints, multicast scouting off."""
    env = os.environ.get("ZENOH_CONFIG")
    if cfg.config_file:
        conf = zenoh.Config.from_file(cfg.config_file)
    else:
        conf = zenoh.Config.from_file(env) if (cfg.use_env_config and env) else zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    # Express messages go one per batch: give bursts (the plant publishes 2N + 2 at once) room in the
    # queues, and ride out a few ms without CPU before dropping (still DROP: a publisher never blocks).
    for prio, batches in TX_QUEUE_BATCHES.items():
        conf.insert_json5(f"transport/link/tx/queue/size/{prio}", str(batches))
    conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(DROP_WAIT_US))
    return conf


class Wakeup:
    """A select()-able flag: Zenoh callbacks :meth:`notify`, a loop selects on :meth:`fileno`."""

    def __init__(self) -> None:
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)

    def fileno(self) -> int:
        return self._r.fileno()

    def notify(self) -> None:
        try:
            self._w.send(b"\x01")
        except (BlockingIOError, OSError):
            pass  # already pending (buffer full) or closing

    def drain(self) -> None:
        """Consume the pending notifications: one read (a stream socket hands over every pending byte, up to
        4096; beyond that the flag stays set and the next select returns at once)."""
        try:
            self._r.recv(4096)
        except (BlockingIOError, OSError):
            pass

    def close(self) -> None:
        self._r.close()
        self._w.close()


class TypedPublisher(Generic[M]):
    """Publishes one message type on one key; stamps ``seq``; refuses (and counts) invalid messages."""

    def __init__(self, pub: Any, cls: type[M], key: str) -> None:
        self._pub = pub
        self.cls = cls
        self.key = key
        self.seq = 0
        self.sent = 0
        self.refused = 0
        self.last_error: str | None = None

    def put(self, msg: M) -> bool:
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.key}: expected {self.cls.__name__}, got {type(msg).__name__}")
        try:
            data = encode(msgspec.structs.replace(msg, seq=self.seq))
        except MessageError as e:
            self.refused += 1
            self.last_error = str(e)
            return False
        self._pub.put(data)
        self.seq += 1
        self.sent += 1
        return True


class Latest(Generic[M]):
    """Newest valid message on a key, with a TTL on the shared clock. Thread-safe: :meth:`offer` (Zenoh's
    threads) swaps the held message and its counters under a lock; readers take the held message with one
    reference read, which is atomic."""

    def __init__(self, cls: type[M], ttl_ns: int, on_update: Callable[[M], None] | None = None) -> None:
        self.cls = cls
        self.ttl_ns = int(ttl_ns)
        self._on_update = on_update
        self._lock = threading.Lock()
        self._msg: M | None = None
        self._rx_mono_ns: int | None = None
        self.received = 0
        self.rejected = 0
        """Undecodable or invalid messages (never stored)."""
        self.out_of_order = 0
        """Valid messages older than the one held (dropped)."""
        self.stale_reads = 0
        self.last_error: str | None = None

    def offer(self, data: bytes) -> M | None:
        """Decode, validate and keep ``data`` if it is newer than what is held (the subscriber callback)."""
        try:
            msg = decode(data, self.cls)
        except MessageError as e:
            with self._lock:
                self.rejected += 1
                self.last_error = str(e)
            return None
        with self._lock:
            if self._msg is not None and msg.t_ns < self._msg.t_ns:
                self.out_of_order += 1
                return None
            self._msg = msg
            self._rx_mono_ns = time.monotonic_ns()
            self.received += 1
        if self._on_update is not None:
            self._on_update(msg)
        return msg

    def get(self, now_ns: int) -> M | None:
        """The held message if it is fresh at ``now_ns`` (shared clock), else None."""
        msg = self._msg  # one read of one reference: atomic, no lock needed (the counters below take it)
        if msg is None:
            return None
        age = now_ns - msg.t_ns
        if age > self.ttl_ns or age < -self.ttl_ns:
            with self._lock:
                self.stale_reads += 1
            return None
        return msg

    def peek(self) -> M | None:
        """The held message regardless of age (displays and logs only, never control)."""
        return self._msg

    def age_ns(self, now_ns: int) -> int | None:
        msg = self._msg
        return None if msg is None else now_ns - msg.t_ns

    def rx_age_s(self) -> float | None:
        """Wall-clock seconds since the last valid message arrived."""
        rx = self._rx_mono_ns
        return None if rx is None else (time.monotonic_ns() - rx) * 1e-9


@dataclass
class LivelinessWatch:
    """Which liveliness tokens under a key expression are present, with a log of changes."""

    keys: TeamKeys
    on_change: Callable[[str, bool], None] | None = None
    present: set[str] = field(default_factory=set)
    events: list[tuple[int, str, bool]] = field(default_factory=list)
    """(monotonic ns, key, alive) for every PUT/DELETE seen."""
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _alive_keys: dict[tuple[str, int], str] = field(default_factory=dict, init=False, repr=False)
    """(role, index) → token key, as :meth:`TeamKeys.alive` spells it (built once per pair)."""

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if alive:
                self.present.add(key)
            else:
                self.present.discard(key)
            self.events.append((time.monotonic_ns(), key, alive))
        if self.on_change is not None:
            self.on_change(key, alive)

    def alive(self, role: str) -> set[int]:
        """Indices of ``role`` whose token is present."""
        out: set[int] = set()
        with self._lock:
            keys = list(self.present)
        for k in keys:
            parsed = self.keys.parse_alive(k)
            if parsed is not None and parsed[0] == role:
                out.add(parsed[1])
        return out

    def is_alive(self, role: str, i: int = 0) -> bool:
        try:
            key = self._alive_keys[role, i]
        except KeyError:  # first ask
            key = self._alive_keys[role, i] = self.keys.alive(role, i)
        except TypeError:  # an unhashable index: TeamKeys.alive judges it
            key = self.keys.alive(role, i)
        return key in self.present  # one set lookup: atomic against on_sample's add/discard, no lock needed


class Bus:
    """One process's Zenoh session (``with Bus(cfg) as bus:``)."""

    def __init__(self, cfg: BusConfig, open_timeout_s: float = 10.0) -> None:
        self.cfg = cfg
        self.keys = TeamKeys(cfg.team)
        self.open_timeout_s = open_timeout_s
        self.session: Any = None
        self._declared: list[Any] = []

    def __enter__(self) -> Bus:
        deadline = time.monotonic() + self.open_timeout_s
        while True:  # a client started just before its router retries until the router listens
            try:
                self.session = zenoh.open(zenoh_config(self.cfg))
                break
            except zenoh.ZError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.1)
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - best effort while closing
                pass
        self._declared = []
        if self.session is not None:
            self.session.close()
            self.session = None

    # ------------------------------------------------------------------ publishing
    def publisher(self, key: str, cls: type[M]) -> TypedPublisher[M]:
        info = self.keys.parse(key)
        q = qos_for(info.kind if info is not None else "")
        pub = self._s.declare_publisher(key, congestion_control=q.congestion_control, priority=q.priority,
                                        express=q.express)
        self._declared.append(pub)
        return TypedPublisher(pub, cls, key)

    # ------------------------------------------------------------------ subscribing
    def latest(self, key: str, cls: type[M], ttl_s: float | None = None,
               on_update: Callable[[M], None] | None = None, *, direct: bool = False) -> Latest[M]:
        """Subscribe ``key`` into a :class:`Latest` holder (TTL: ``ttl_s`` or the kind's default).

        ``direct``: decode (and call ``on_update``) in the Zenoh thread that received the sample instead of
        handing it to a Python thread first (zenoh-python's default): one thread switch less per message, but
        that receiving thread waits while another Python thread holds the GIL, so ``on_update`` must be short."""
        if ttl_s is None:
            info = self.keys.parse(key)
            ttl_s = DEFAULT_TTL_S.get(info.kind, 0.1) if info is not None else 0.1
        holder: Latest[M] = Latest(cls, int(ttl_s * 1e9), on_update)
        sub = self._s.declare_subscriber(key, zenoh.handlers.Callback(
            lambda s: holder.offer(s.payload.to_bytes()), indirect=not direct))
        self._declared.append(sub)
        return holder

    def subscribe_raw(self, keyexpr: str, callback: Callable[[str, bytes], None]) -> None:
        """Every sample on ``keyexpr`` as (key, payload bytes) (the recorder)."""
        sub = self._s.declare_subscriber(keyexpr, lambda s: callback(str(s.key_expr), s.payload.to_bytes()))
        self._declared.append(sub)

    # ------------------------------------------------------------------ liveliness
    def token(self, role: str, i: int = 0) -> Any:
        """Declare ``qmhil/<team>/alive/<role>/<i>`` for the life of this session."""
        tok = self._s.liveliness().declare_token(self.keys.alive(role, i))
        self._declared.append(tok)
        return tok

    def watch_liveliness(self, role: str | None = None,
                         on_change: Callable[[str, bool], None] | None = None) -> LivelinessWatch:
        w = LivelinessWatch(self.keys, on_change)
        sub = self._s.liveliness().declare_subscriber(self.keys.alive_all(role), w.on_sample, history=True)
        self._declared.append(sub)
        return w

    @property
    def _s(self) -> Any:
        if self.session is None:
            raise RuntimeError("Bus is not open (use it in a with block)")
        return self.session
