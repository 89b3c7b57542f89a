"""``qmhil keys init``: 32-byte keys, modes 0600/0700, idempotent, refuses another team's directory."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from qmhil.cli import main
from qmhil.security.keys import (
    KEY_BYTES,
    KeysError,
    default_keys_dir,
    init_keys,
    load_signing_key,
    signing_key_path,
    zenoh_client_config,
    zenoh_router_config,
)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_keys_modes_sizes_and_layout(tmp_path: Path) -> None:
    d = tmp_path / "keys"
    rep = init_keys(d, "team", 3)
    keys = [signing_key_path(d, i).read_bytes() for i in range(3)]
    assert all(len(k) == KEY_BYTES for k in keys) and len(set(keys)) == 3
    dirs = [d, d / "mavlink", d / "zenoh"]
    assert all(_mode(x) == 0o700 for x in dirs)
    files = [p for p in d.rglob("*") if p.is_file()]
    assert files and all(_mode(p) == 0o600 for p in files)
    assert len(rep.created) == 3 + 4 + 3  # 3 keys, 7 passwords (supervisor, plant, recorder, monitor, 3 agents)
    conf = json.loads(zenoh_client_config(d, "agent", 2).read_text())
    assert conf["transport"]["auth"]["usrpwd"]["user"] == "agent-2"
    router = json.loads(zenoh_router_config(d).read_text())
    creds = Path(router["transport"]["auth"]["usrpwd"]["dictionary_file"])
    assert creds.is_absolute() and creds.exists()
    lines = dict(line.split(":", 1) for line in creds.read_text().splitlines())
    assert lines["agent-2"] == conf["transport"]["auth"]["usrpwd"]["password"]
    assert router["access_control"]["enabled"] and router["access_control"]["default_permission"] == "deny"
    assert load_signing_key(d, 1) == keys[1]


def test_init_is_idempotent_and_force_replaces(tmp_path: Path) -> None:
    d = tmp_path / "keys"
    init_keys(d, "team", 2)
    before = _snapshot(d)
    rep = init_keys(d, "team", 2)
    assert not rep.created and not rep.written and _snapshot(d) == before
    grown = init_keys(d, "team", 3)  # one more vehicle: its key and password added, the rest kept
    assert set(grown.created) == {str(signing_key_path(d, 2)), "password of agent-2"}
    after = _snapshot(d)
    assert after["mavlink/vehicle-0.key"] == before["mavlink/vehicle-0.key"]
    forced = init_keys(d, "team", 3, force=True)
    assert len(forced.created) == 10 and _snapshot(d)["mavlink/vehicle-0.key"] != before["mavlink/vehicle-0.key"]


def test_loose_modes_are_tightened_and_a_readable_key_is_refused(tmp_path: Path) -> None:
    d = tmp_path / "keys"
    init_keys(d, "team", 1)
    key = signing_key_path(d, 0)
    os.chmod(key, 0o644)
    with pytest.raises(KeysError, match="readable by other users"):
        load_signing_key(d, 0)
    os.chmod(d, 0o755)
    rep = init_keys(d, "team", 1)
    assert str(key) in rep.tightened and str(d) in rep.tightened
    assert _mode(key) == 0o600 and _mode(d) == 0o700 and len(load_signing_key(d, 0)) == KEY_BYTES


def test_another_teams_directory_is_refused(tmp_path: Path) -> None:
    d = tmp_path / "keys"
    init_keys(d, "red", 2)
    with pytest.raises(KeysError, match="team 'red'"):
        init_keys(d, "blue", 2)
    with pytest.raises(KeysError, match="no signing key"):
        load_signing_key(d, 5)


def test_default_directory_is_outside_the_repository(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("QMHIL_KEYS_DIR", str(tmp_path / "base"))
    assert default_keys_dir("transport") == tmp_path / "base" / "transport"
    monkeypatch.delenv("QMHIL_KEYS_DIR")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    assert default_keys_dir("transport") == tmp_path / "xdg" / "qmhil" / "keys" / "transport"


def test_cli_keys_init(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "cli-keys"
    assert main(["keys", "init", str(d), "--team", "transport", "--vehicles", "3"]) == 0
    assert "created 10 secrets" in capsys.readouterr().out
    assert main(["keys", "init", str(d), "--team", "transport", "--vehicles", "3"]) == 0
    assert "created 0 secrets, kept 10" in capsys.readouterr().out
    assert main(["keys", "init", str(d), "--team", "other", "--vehicles", "3"]) == 2  # another team's: refused
