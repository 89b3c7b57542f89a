"""``qmhil router``: a Zenoh router (zenoh-python in router mode) listening on the scenario's endpoint.

No zenohd is needed: every other qmhil process connects to this one in client mode. It holds the
liveliness token ``qmhil/<team>/alive/router/0`` and runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

from dataclasses import replace

from qmhil.bus.session import Bus
from qmhil.config import Scenario
from qmhil.procs.common import bus_config, emit_stats, log, stop_on_signals

__all__ = ["main"]


def main(scenario: Scenario, *, endpoint: str | None = None, lease_ms: int | None = None) -> int:
    cfg = bus_config(scenario, mode="router", endpoint=endpoint, role="router")
    if lease_ms is not None:
        cfg = replace(cfg, lease_ms=lease_ms)
    with stop_on_signals() as stop, Bus(cfg) as bus:
        bus.token("router")
        log("router", f"listening on {', '.join(cfg.listen)} (team {cfg.team})")
        while not stop.wait(0.5):
            pass
    emit_stats("router", 0, {"listen": list(cfg.listen)})
    return 0
