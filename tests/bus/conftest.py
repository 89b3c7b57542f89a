"""Fixtures for bus tests: a loopback Zenoh router on a free port, in this process."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from bus_helpers import free_tcp_port

from qmhil.bus.session import Bus, BusConfig


@pytest.fixture
def router() -> Iterator[tuple[Bus, str]]:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig("t", "router", (), (endpoint,))) as bus:
        yield bus, endpoint
