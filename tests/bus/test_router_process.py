"""``qmhil router`` as an OS process: clients exchange messages through it; SIGINT stops it cleanly."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from bus_helpers import client, free_tcp_port, kill_group, project_env
from test_session import wait_for

from qmhil.bus import messages as bm

ROOT = Path(__file__).resolve().parents[2]


def test_router_process_relays_and_stops_on_sigint() -> None:
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "qmhil.cli", "router", str(ROOT / "configs/transport.toml"),
         "--set", f"network.zenoh_router_endpoint={ep}", "--set", "security.zenoh_auth=false"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=project_env(), start_new_session=True,
    )  # fmt: skip
    try:
        with client(ep, team="transport") as a, client(ep, team="transport") as b:
            w = b.watch_liveliness("router")
            assert wait_for(lambda: w.is_alive("router"))
            holder = b.latest(b.keys.ft(0), bm.FtSample, ttl_s=1.0)
            pub = a.publisher(a.keys.ft(0), bm.FtSample)
            assert wait_for(lambda: pub.put(bm.FtSample(t_ns=1, vehicle=0, f_S=(1.0, 2.0, 3.0))) and holder.received)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err.decode()
        assert b"QMHIL_STATS" in out
    finally:
        kill_group(proc)
