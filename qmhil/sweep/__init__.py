"""Envelope sweeps: fly many scenario variants of one base config and tabulate what the team holds.

* :mod:`qmhil.sweep.variants` — pure: one raw scenario per case from a base and named axes (payload, μ,
  shape and size, the grasp ring, carry speed and distance, seeds, dotted overrides);
* :mod:`qmhil.sweep.grid` — the grid file (TOML ``[sweep]``): base, axes, design, heat-map pairs;
* :mod:`qmhil.sweep.preflight` — the pre-flight check's verdict per case (``qmhil.check`` when present);
* :mod:`qmhil.sweep.execute` — one case in a worker; local process pool or Dask; atomic case records;
* :mod:`qmhil.sweep.results` — the table, heat maps and report;
* :mod:`qmhil.sweep.main` — ``qmhil sweep``: resumable orchestration.

See ``docs/envelope.md``.
"""

from qmhil.sweep.grid import Grid, GridError, load_grid
from qmhil.sweep.main import SweepResult, run_sweep, sweep_main

__all__ = ["Grid", "GridError", "SweepResult", "load_grid", "run_sweep", "sweep_main"]
