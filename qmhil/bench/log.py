"""``qmhil bench log``: peak memory of ``qmhil log summary`` on a long recording (budget 300 MB).

Synthesises a recording with the topics, rates and payload shapes of a real ``qmhil run`` (default: 10 minutes
of the 6-vehicle transport scenario, ~1.9 million messages) by feeding plausible, varying plant states and node
outputs through the runner's own :class:`~qmhil.recording.topics.RunTopics` into an
:class:`~qmhil.recording.McapRecorder`, then runs ``qmhil log summary --json`` on it in a subprocess and reads
that child's peak resident set size (``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["BUDGET_MB", "main", "measure_summary", "synthesise"]

BUDGET_MB = 300.0
CONFIGS = Path(__file__).resolve().parents[2] / "configs"
_POOL = 997  # distinct synthetic states (prime, ~1 s of plant ticks), cycled with advancing time


class _NoMetrics:
    def on_message(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None:
        pass


def synthesise(path: str | Path, minutes: float = 10.0, scenario: str | Path = CONFIGS / "transport6.toml",
               seed: int = 0) -> int:
    """Write a ``minutes``-long recording of ``scenario``'s team to ``path``; returns the message count."""
    from qmhil.config import load_scenario, scenario_to_dict
    from qmhil.plant import Plant
    from qmhil.recording import McapRecorder, recording_metadata
    from qmhil.recording.topics import RunTopics

    sc = load_scenario(scenario)
    n = len(sc.vehicles)
    rng = np.random.default_rng(seed)
    plant = Plant(sc)
    ps0 = plant.initial_state()
    states = [_perturbed(ps0, rng) for _ in range(_POOL)]
    dt_ns = plant.dt_ns
    sup_every = round(1e9 / sc.rates.supervisor_hz) // dt_ns
    ag_every = round(1e9 / sc.rates.agent_hz) // dt_ns
    steps = int(round(minutes * 60e9 / dt_ns))
    meta = {"scenario": {"toml_as_loaded": json.dumps(scenario_to_dict(sc))},
            "qmhil": {"runner": "bench.log (synthetic)"}, **recording_metadata(sc)}
    m_arm = len(sc.vehicles[0].links)
    with McapRecorder(path, meta) as rec:
        topics = RunTopics(plant, rec.write, _NoMetrics())
        for k in range(steps):
            t_ns = k * dt_ns
            ps = dataclasses.replace(states[k % _POOL], t_ns=t_ns)
            if k % sup_every == 0:
                alloc = SimpleNamespace(feasible=bool(rng.random() > 0.01), residual=float(rng.random() * 1e-6),
                                        forces_W=rng.normal(0, 2, (n, 3)))
                ref = SimpleNamespace(p_W=ps.object.p_W + rng.normal(0, 0.01, 3), v_W=rng.normal(0, 0.1, 3))
                topics.supervisor(t_ns, ps, ref, alloc, rng.normal(0, 1, 6), float(rng.gamma(4.0, 200.0)),
                                  0.4 + 0.01 * float(rng.random()))
            if k % ag_every == 0:
                topics.contacts(t_ns, ps)
                for i in range(n):
                    topics.agent(t_ns, i, SimpleNamespace(f_e_d_W=rng.normal(0, 2, 3)), _agent_out(rng, m_arm))
            topics.plant(k, dataclasses.replace(ps, t_ns=t_ns + dt_ns))
        topics.end(steps * dt_ns, duration_s=steps * dt_ns * 1e-9, wall_s=1.0, steps=steps)
        return rec.messages_written


# Linux carries the pre-exec RSS of a forked (or vforked) child into its ru_maxrss, so a child spawned from this
# (large) process would report at least this process's RSS. The summary therefore runs as the child of a
# stdlib-only wrapper, which reports RUSAGE_CHILDREN for it alone.
_WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
r = subprocess.run(sys.argv[1:], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
wall = time.perf_counter() - t0
print(json.dumps({"rc": r.returncode, "stdout": r.stdout, "stderr": r.stderr, "wall_s": wall,
                  "maxrss_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
                  "wrapper_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def measure_summary(path: str | Path) -> dict[str, float]:
    """Run ``qmhil log summary --json`` on ``path`` in a child process: its peak RSS (MB) and wall time."""
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    cmd = [sys.executable, "-m", "qmhil.cli", "log", "summary", str(path), "--json"]
    w = subprocess.run([sys.executable, "-c", _WRAPPER, *cmd], env=env, capture_output=True, text=True, check=True)
    r = json.loads(w.stdout)
    if r["rc"] != 0:
        raise RuntimeError(f"qmhil log summary failed ({r['rc']}): {r['stderr'].strip()}")
    json.loads(r["stdout"])
    return {"peak_rss_mb": r["maxrss_kib"] / 1024.0, "wall_s": r["wall_s"], "wrapper_rss_mb": r["wrapper_kib"] / 1024.0}


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    ap = argparse.ArgumentParser(prog="qmhil bench log")
    ap.add_argument("--minutes", type=float, default=10.0, help="recording length (default 10)")
    ap.add_argument("--scenario", default=str(CONFIGS / "transport6.toml"), help="team to synthesise")
    ap.add_argument("--keep", help="write the recording here and keep it (default: a temporary file)")
    a = ap.parse_args(argv)
    con = Console(stderr=True)
    with tempfile.TemporaryDirectory(prefix="qmhil_bench_log_") as tmp:
        path = Path(a.keep) if a.keep else Path(tmp) / "synthetic.mcap"
        t0 = time.perf_counter()
        with con.status(f"synthesising {a.minutes:g} min recording ..."):
            n_msgs = synthesise(path, a.minutes, a.scenario)
        t_write = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        with con.status("qmhil log summary ..."):
            m = measure_summary(path)
    t = Table(title=f"qmhil log summary on a {a.minutes:g}-minute recording ({Path(a.scenario).stem})")
    for col in ("messages", "file MB", "write s", "summary s", "peak RSS MB", "budget MB", "ok"):
        t.add_column(col, justify="right")
    ok = m["peak_rss_mb"] <= BUDGET_MB
    t.add_row(str(n_msgs), f"{size_mb:.0f}", f"{t_write:.0f}", f"{m['wall_s']:.1f}", f"{m['peak_rss_mb']:.0f}",
              f"{BUDGET_MB:.0f}", "yes" if ok else "NO")
    Console().print(t)
    return 0 if ok else 1


# ---------------------------------------------------------------------------------------------- private
def _perturbed(ps: Any, rng: np.random.Generator) -> Any:
    o = ps.object
    obj = dataclasses.replace(o, p_W=o.p_W + rng.normal(0, 0.05, 3), v_W=rng.normal(0, 0.1, 3),
                              q_WO=_unit(np.array([1.0, *rng.normal(0, 0.02, 3)])))
    vehicles = tuple(dataclasses.replace(v, q=v.q + rng.normal(0, 0.02, v.q.shape), v=rng.normal(0, 0.1, v.v.shape),
                                         rotor_thrust_N=v.rotor_thrust_N + rng.normal(0, 0.3, 4))
                     for v in ps.vehicles)
    contacts = tuple(dataclasses.replace(c, f_e_W=c.f_e_W + rng.normal(0, 0.5, 3), anchor_O=c.anchor_O + 0.0,
                                         f_n_N=float(abs(rng.normal(2, 0.5))), f_t_N=float(abs(rng.normal(0, 0.5))),
                                         margin_N=float(abs(rng.normal(1, 0.3))), slipping=bool(rng.random() < 0.01))
                     for c in ps.contacts)
    return dataclasses.replace(ps, object=obj, vehicles=vehicles, contacts=contacts)


def _agent_out(rng: np.random.Generator, m_arm: int) -> Any:
    ctrl = SimpleNamespace(sigma=float(rng.random()), omega_c=float(1 + 9 * rng.random()),
                           acc_lpf_W=rng.normal(0, 0.1, 3), feedback_W=rng.normal(0, 0.1, 3),
                           zeta_W=rng.normal(0, 0.1, 3 + m_arm), p_e_W=rng.normal(0, 1, 3), p_e_d_W=rng.normal(0, 1, 3))
    return SimpleNamespace(f_hat_W=rng.normal(0, 2, 3), f_lpf_W=rng.normal(0, 2, 3),
                           q_d_WB=_unit(np.array([1.0, *rng.normal(0, 0.05, 3)])), thrust_norm=float(rng.random()),
                           joint_torque_Nm=rng.normal(0, 1, m_arm), ctrl=ctrl)


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q)
