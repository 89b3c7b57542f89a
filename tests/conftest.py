"""Session-wide test setup: the team keys (``qmhil keys init``) live in a temporary directory.

``QMHIL_KEYS_DIR`` points there for the whole session (children inherit it), so runs that make keys on first
use (``qmhil sitl``) never write to the user's ``~/.config/qmhil/keys``."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def _keys_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    old = os.environ.get("QMHIL_KEYS_DIR")
    os.environ["QMHIL_KEYS_DIR"] = str(tmp_path_factory.mktemp("qmhil-keys"))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("QMHIL_KEYS_DIR", None)
        else:
            os.environ["QMHIL_KEYS_DIR"] = old
