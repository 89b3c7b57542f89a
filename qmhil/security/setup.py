"""How each process turns the scenario's ``[security]`` table into keys, signing configs and Zenoh credentials.

* :func:`ensure_keys`: ``qmhil sitl`` makes the team's keys on first use (idempotent, see
  :func:`qmhil.security.keys.init_keys`); single processes (``qmhil agent`` …) only load them.
* :func:`zenoh_config_file`: the JSON5 file a process's Zenoh session starts from: the router's config
  (authentication, access control) or the role's client credentials; None when ``zenoh_auth`` is off.
* :func:`agent_signing` / :func:`autopilot_signing`: the MAVLink signing config of vehicle *i*'s link, agent
  side (strict: it accepts no unsigned frame, its autopilot signs everything) and autopilot side (PX4's
  unsigned allow-list). Both sides' signing timestamps follow the wall clock in SITL
  (:func:`wall_clock_offset_10us`), as PX4's do; the in-process runner uses a fixed epoch
  (:data:`INPROCESS_SIGNING_OFFSET_10US`) and a key derived from the scenario (:func:`inprocess_key`), so
  its runs stay deterministic and need no key files, over the same codec path.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

from qmhil.config import Scenario
from qmhil.link.codec import SigningConfig, signing_offset_for_wall_clock
from qmhil.security.keys import (
    KeysReport,
    init_keys,
    keys_dir_for,
    load_signing_key,
    zenoh_client_config,
    zenoh_router_config,
)

__all__ = ["INPROCESS_SIGNING_OFFSET_10US", "agent_signing", "autopilot_signing", "ensure_keys", "inprocess_key",
           "keys_dir", "wall_clock_offset_10us", "zenoh_config_file"]

INPROCESS_SIGNING_OFFSET_10US = (1_735_689_600 - 1_420_070_400) * 100_000
"""In-process runs: link time 0 signs as 2025-01-01T00:00:00Z (10 µs units since 2015-01-01)."""


def keys_dir(sc: Scenario) -> Path:
    return keys_dir_for(sc.security.keys_dir, sc.team.name)


def ensure_keys(sc: Scenario) -> KeysReport | None:
    """Make (or complete) the team's keys if signing or Zenoh authentication is on; None if both are off."""
    s = sc.security
    if not (s.signing or s.zenoh_auth):
        return None
    return init_keys(keys_dir(sc), sc.team.name, len(sc.vehicles))


def zenoh_config_file(sc: Scenario, role: str, index: int = 0) -> str | None:
    """The Zenoh config file of process ``role`` (``router``: the router's; else the role's credentials)."""
    if not sc.security.zenoh_auth:
        return None
    d = keys_dir(sc)
    path = zenoh_router_config(d) if role == "router" else zenoh_client_config(d, role, index)
    if not path.exists():
        from qmhil.config import ConfigError

        raise ConfigError(f"security.zenoh_auth: {path} is missing (run `qmhil keys init {d}`, or `qmhil sitl` "
                          "makes the keys on first use)")
    return str(path)


def wall_clock_offset_10us() -> int:
    """``timestamp_offset_10us`` making a process's signing timestamps the wall clock (at link time 0)."""
    return signing_offset_for_wall_clock(0, time.time_ns())


def agent_signing(sc: Scenario, vehicle: int, offset_10us: int, key: bytes | None = None) -> SigningConfig | None:
    """Agent ``vehicle``'s side of its autopilot link: signs everything, accepts no unsigned frame."""
    if not sc.security.signing:
        return None
    k = key if key is not None else load_signing_key(keys_dir(sc), vehicle)
    return SigningConfig(k, link_id=0, timestamp_offset_10us=offset_10us, allow_unsigned_msgids=frozenset())


def autopilot_signing(sc: Scenario, vehicle: int, offset_10us: int, key: bytes | None = None) -> SigningConfig | None:
    """Autopilot ``vehicle``'s signing (its key, PX4's unsigned allow-list; the mock sets each link's id)."""
    if not sc.security.signing:
        return None
    k = key if key is not None else load_signing_key(keys_dir(sc), vehicle)
    return SigningConfig(k, timestamp_offset_10us=offset_10us)


def inprocess_key(sc: Scenario, vehicle: int) -> bytes:
    """A 32-byte signing key for vehicle ``vehicle`` of an in-process run, derived from the scenario (not a
    secret: the links never leave the process; derived so that a run is the same run every time)."""
    seed = f"qmhil in-process signing key/{sc.team.name}/{vehicle}/{sc.random_seed}".encode()
    return hashlib.sha256(seed).digest()
