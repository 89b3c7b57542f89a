"""``qmhil keys init``: a team's secrets on disk, and where each process finds its own.

Layout of a keys directory (mode 0700; every file 0600, written atomically)::

    manifest.json            team name and vehicle count the directory was made for
    mavlink/vehicle-<i>.key  32 random bytes: MAVLink 2 signing key of vehicle i (agent i and autopilot i)
    zenoh/credentials.txt    the router's user/password dictionary (``user:password`` per line)
    zenoh/router.json5       the router's Zenoh config: authentication + access control (qmhil.security.acl)
    zenoh/<user>.json5       one client config per process (its user name and password): supervisor,
                             agent-<i>, plant, recorder, monitor (the orchestrator's display, benchmarks)

Default location (:func:`default_keys_dir`): ``$QMHIL_KEYS_DIR/<team>`` if ``QMHIL_KEYS_DIR`` is set, else
``$XDG_CONFIG_HOME/qmhil/keys/<team>`` (``~/.config/qmhil/keys/<team>``): outside the repository, so a clone
never carries them. :func:`init_keys` is idempotent: existing keys and passwords are kept (``force``
replaces them), missing ones are added (a team grown by a vehicle), the derived configs are rewritten only
when their content changes, and modes looser than 0700/0600 are tightened. A directory made for another
team is refused. The keys are read back by :func:`load_signing_key` (which refuses a key file other users
can read) and :func:`zenoh_client_config` / :func:`zenoh_router_config`.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path

from qmhil.config import ConfigError
from qmhil.security.acl import role_grants, role_user, router_config

__all__ = ["KEY_BYTES", "KeysError", "KeysReport", "default_keys_dir", "init_keys", "keys_dir_for",
           "load_signing_key", "signing_key_path", "zenoh_client_config", "zenoh_router_config"]

KEY_BYTES = 32
_DIR_MODE = 0o700
_FILE_MODE = 0o600
_MANIFEST_VERSION = 1
_FIXED_USERS = ("supervisor", "plant", "recorder", "monitor")


class KeysError(ConfigError):
    """A keys directory that cannot be used (missing, another team's, a key file others can read)."""


@dataclass
class KeysReport:
    """What :func:`init_keys` did."""

    path: Path
    created: list[str] = field(default_factory=list)
    """Secrets generated (signing keys, passwords)."""
    kept: list[str] = field(default_factory=list)
    written: list[str] = field(default_factory=list)
    """Derived files (re)written because their content changed."""
    tightened: list[str] = field(default_factory=list)
    """Paths whose mode was looser than 0700/0600."""


def default_keys_dir(team: str) -> Path:
    """``$QMHIL_KEYS_DIR/<team>``, else ``$XDG_CONFIG_HOME/qmhil/keys/<team>`` (``~/.config/qmhil/keys/<team>``)."""
    env = os.environ.get("QMHIL_KEYS_DIR")
    if env:
        return Path(env).expanduser() / team
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base).expanduser() / "qmhil" / "keys" / team


def keys_dir_for(keys_dir: str, team: str) -> Path:
    """The scenario's ``security.keys_dir`` ("" = :func:`default_keys_dir`), as an absolute path."""
    return (Path(keys_dir).expanduser() if keys_dir else default_keys_dir(team)).absolute()


def signing_key_path(keys_dir: Path, vehicle: int) -> Path:
    return Path(keys_dir) / "mavlink" / f"vehicle-{int(vehicle)}.key"


def zenoh_client_config(keys_dir: Path, role: str, index: int = 0) -> Path:
    """The JSON5 client config (user name and password) of process ``role`` (``index``: the agent's vehicle)."""
    return Path(keys_dir) / "zenoh" / f"{role_user(role, index)}.json5"


def zenoh_router_config(keys_dir: Path) -> Path:
    return Path(keys_dir) / "zenoh" / "router.json5"


def init_keys(keys_dir: Path, team: str, n_vehicles: int, *, force: bool = False) -> KeysReport:
    """Create (or complete) the keys directory of ``team`` with ``n_vehicles`` (module docstring)."""
    if n_vehicles < 1:
        raise KeysError(f"a team needs at least one vehicle, got {n_vehicles}")
    root = Path(keys_dir).expanduser().absolute()
    rep = KeysReport(root)
    manifest_path = root / "manifest.json"
    if manifest_path.exists() and not force:
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise KeysError(f"{manifest_path}: unreadable ({e}); use --force to make new keys") from None
        if manifest.get("team") != team:
            raise KeysError(f"{root} holds the keys of team {manifest.get('team')!r}, not {team!r} "
                            "(choose another directory, or --force to replace them)")
    for d in (root, root / "mavlink", root / "zenoh"):
        _mkdir(d, rep)
    for i in range(n_vehicles):
        path = signing_key_path(root, i)
        if path.exists() and not force:
            if len(path.read_bytes()) != KEY_BYTES:
                raise KeysError(f"{path}: not a {KEY_BYTES}-byte key (use --force to make new keys)")
            _tighten(path, _FILE_MODE, rep)
            rep.kept.append(str(path))
        else:
            _write(path, secrets.token_bytes(KEY_BYTES))
            rep.created.append(str(path))
    users = [*_FIXED_USERS, *(role_user("agent", i) for i in range(n_vehicles))]
    creds_path = root / "zenoh" / "credentials.txt"
    old = {} if force else _read_credentials(creds_path)
    creds: dict[str, str] = {}
    for user in users:
        if user in old:
            creds[user] = old[user]
            rep.kept.append(f"password of {user}")
        else:
            creds[user] = secrets.token_urlsafe(24)
            rep.created.append(f"password of {user}")
    for user, pw in old.items():  # a shrunk team keeps its extra users' passwords (not granted anything)
        creds.setdefault(user, pw)
    _update(creds_path, "".join(f"{u}:{p}\n" for u, p in creds.items()).encode(), rep)
    for user in users:
        conf = {"transport": {"auth": {"usrpwd": {"user": user, "password": creds[user]}}}}
        _update(root / "zenoh" / f"{user}.json5", (json.dumps(conf, indent=2) + "\n").encode(), rep)
    router = router_config(team, role_grants(team, n_vehicles), str(creds_path))
    _update(zenoh_router_config(root), (json.dumps(router, indent=2) + "\n").encode(), rep)
    manifest = {"version": _MANIFEST_VERSION, "team": team, "n_vehicles": n_vehicles}
    _update(manifest_path, (json.dumps(manifest, indent=2) + "\n").encode(), rep)
    return rep


def load_signing_key(keys_dir: Path, vehicle: int) -> bytes:
    """Vehicle ``vehicle``'s 32-byte signing key; :class:`KeysError` if missing, malformed or readable by others."""
    path = signing_key_path(keys_dir, vehicle)
    try:
        st = path.stat()
        data = path.read_bytes()
    except FileNotFoundError:
        raise KeysError(f"{path}: no signing key for vehicle {vehicle} (run `qmhil keys init {keys_dir}`)") from None
    if st.st_mode & 0o077:
        raise KeysError(f"{path}: readable by other users (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    if len(data) != KEY_BYTES:
        raise KeysError(f"{path}: {len(data)} bytes, expected a {KEY_BYTES}-byte key")
    return data


# ---------------------------------------------------------------------------------------------- private
def _mkdir(d: Path, rep: KeysReport) -> None:
    if d.exists():
        _tighten(d, _DIR_MODE, rep)
    else:
        d.mkdir(parents=True, mode=_DIR_MODE)
        os.chmod(d, _DIR_MODE)  # mkdir's mode is masked by the umask


def _tighten(p: Path, mode: int, rep: KeysReport) -> None:
    if stat.S_IMODE(p.stat().st_mode) & ~mode:
        os.chmod(p, mode)
        rep.tightened.append(str(p))


def _write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` with mode 0600 from the first byte (temporary file, then rename)."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _FILE_MODE)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _update(path: Path, data: bytes, rep: KeysReport) -> None:
    if path.exists() and path.read_bytes() == data:
        _tighten(path, _FILE_MODE, rep)
        return
    _write(path, data)
    rep.written.append(str(path))


def _read_credentials(path: Path) -> dict[str, str]:
    if not path.exists():
        return {}
    out: dict[str, str] = {}
    for line in path.read_text().splitlines():
        user, sep, pw = line.partition(":")
        if sep and user and pw:
            out[user] = pw
    return out
