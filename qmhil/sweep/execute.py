"""Flying sweep cases: one case in a worker (:func:`run_case`), many on a local process pool or a Dask cluster.

:func:`run_case` never raises: it builds the case's scenario (:func:`qmhil.sweep.variants.make_variant`, then
the config's validation), asks the pre-flight check (:func:`qmhil.sweep.preflight.preflight`; a refused case
is not flown), flies it in process without a recording (:func:`qmhil.runner.inprocess.run_scenario`, capped at
the grid's ``duration_cap_s``) and returns a JSON-ready record. Anything that raises on the way is the
record's ``outcome = "error"`` with ``error = {"stage": "variant" | "config" | "run", "message": ...}``.

Outcome: the run summary's ``outcome`` when the runner reports one (``completed`` | ``set_down`` | ``dropped``
| ``crashed``), else ``crashed`` if the plant state diverged (``RunResult.diverged_at_s``) and ``completed``
otherwise; ``refused`` when the check refused it.

Executors call ``on_done(record)`` in the parent as each case finishes (the parent writes the record): a
:class:`concurrent.futures.ProcessPoolExecutor` (forked workers) or, given a scheduler address,
``dask.distributed`` (``Client(address)``, ``submit`` / ``as_completed``). A worker process that dies takes
its pool with it: the cases not finished then are left unrecorded (a rerun resumes them) and
:class:`SweepInterrupted` says how many.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import platform
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qmhil.sweep.variants import Placement

__all__ = [
    "CaseTask",
    "SweepInterrupted",
    "SweepSetupError",
    "derive_outcome",
    "error_record",
    "load_record",
    "run_case",
    "run_dask",
    "run_local",
    "write_record",
]

OnDone = Callable[[dict[str, Any]], None]


class SweepSetupError(RuntimeError):
    """The sweep cannot start (no dask installed, scheduler unreachable): one line for the CLI, exit 2."""


class SweepInterrupted(RuntimeError):
    """Some cases were left unfinished (a worker died); the records written so far stand."""


@dataclass(frozen=True)
class CaseTask:
    """Everything a worker needs to fly one case (picklable)."""

    case_id: str
    axes: dict[str, Any] = field(compare=False)
    base_raw: dict[str, Any] = field(compare=False, repr=False)
    base_source: str = ""
    fixed: dict[str, Any] = field(default_factory=dict, compare=False)
    placement: Placement = field(default_factory=Placement)
    duration_cap_s: float | None = None
    fingerprint: str = ""


# ---------------------------------------------------------------------------------------------- one case
def run_case(task: CaseTask) -> dict[str, Any]:
    """Fly one case; its record (never raises)."""
    import numpy as np

    from qmhil.config import ConfigError, scenario_from_dict
    from qmhil.sweep.preflight import preflight
    from qmhil.sweep.variants import make_variant

    t0 = time.perf_counter()
    rec = _record(task)
    try:
        raw, info = make_variant(task.base_raw, task.axes, placement=task.placement, fixed=task.fixed)
    except Exception as e:  # VariantError, or a base the variant code did not expect
        return _finish(error_record(task, "variant", e, rec), t0)
    rec["geometry"] = {"standoff_m": info.standoff_m, "base_spacing_m": info.base_spacing_m,
                       "reach_frac": info.reach_frac}
    try:
        sc = scenario_from_dict(raw, source=f"{task.base_source} [{task.case_id}]")
    except ConfigError as e:
        return _finish(error_record(task, "config", e, rec), t0)
    rec["scenario_duration_s"] = sc.duration_s
    verdict = preflight(sc)
    rec["check"] = verdict.check
    rec["binding"] = verdict.binding
    rec["check_sentence"] = verdict.sentence
    if verdict.refused:
        rec["outcome"] = "refused"
        return _finish(rec, t0)
    flown = sc.duration_s if task.duration_cap_s is None else min(sc.duration_s, task.duration_cap_s)
    rec["flown_s"] = flown
    try:
        from qmhil.runner.inprocess import run_scenario

        with np.errstate(over="ignore", invalid="ignore"):  # a diverging loop overflows before it is stopped
            result = run_scenario(sc, duration_s=flown)
    except Exception as e:
        return _finish(error_record(task, "run", e, rec), t0)
    rec["summary"] = _jsonable(result.summary)
    rec["diverged_at_s"] = result.diverged_at_s
    rec["outcome"] = derive_outcome(result.summary, result.diverged_at_s)
    return _finish(rec, t0)


def derive_outcome(summary: Mapping[str, Any], diverged_at_s: float | None) -> str:
    """The summary's ``outcome`` if it has one; else ``crashed`` on divergence, ``completed`` otherwise."""
    got = summary.get("outcome")
    if isinstance(got, str) and got:
        return got
    return "crashed" if diverged_at_s is not None else "completed"


def error_record(task: CaseTask, stage: str, e: BaseException, rec: dict[str, Any] | None = None) -> dict[str, Any]:
    """``rec`` (or a fresh record of ``task``) marked ``outcome = "error"`` at ``stage`` with ``e``'s message."""
    out = dict(rec) if rec is not None else _record(task)
    out["outcome"] = "error"
    out["error"] = {"stage": stage, "message": f"{type(e).__name__}: {e}".splitlines()[0][:500]}
    return out


# ---------------------------------------------------------------------------------------------- records
def write_record(cases_dir: Path, rec: Mapping[str, Any]) -> Path:
    """Write ``cases_dir/<case_id>.json`` atomically (a temporary file in the same directory, then rename)."""
    cases_dir.mkdir(parents=True, exist_ok=True)
    final = cases_dir / f"{rec['case_id']}.json"
    tmp = cases_dir / f".{rec['case_id']}.json.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(rec, indent=1, sort_keys=True, default=str, allow_nan=False) + "\n")
    os.replace(tmp, final)
    return final


def load_record(cases_dir: Path, case_id: str, fingerprint: str) -> dict[str, Any] | None:
    """The finished record of ``case_id`` for this grid fingerprint, or None (missing, unreadable, stale)."""
    p = cases_dir / f"{case_id}.json"
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("case_id") != case_id or rec.get("fingerprint") != fingerprint:
        return None
    if "outcome" not in rec:
        return None
    return rec


# ---------------------------------------------------------------------------------------------- executors
def run_local(tasks: Sequence[CaseTask], workers: int, on_done: OnDone,
              on_start: Callable[[], None] | None = None) -> int:
    """Fly ``tasks`` on a local pool of ``workers`` processes; the number of workers used.

    The workers are forked (where the platform has fork) when the first task is submitted, before
    ``on_start`` (which may start threads, e.g. a progress display) is called. Spawned workers would re-run
    the parent's ``__main__`` — the ``qmhil`` console script — and cannot be relied on.
    """
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    left = {t.case_id for t in tasks}
    if not tasks:
        if on_start is not None:
            on_start()
        return workers
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
    broken = False
    try:
        futs: dict[Future[dict[str, Any]], CaseTask] = {pool.submit(run_case, t): t for t in tasks}
        if on_start is not None:
            on_start()
        for fut in as_completed(futs):
            task = futs[fut]
            try:
                rec = fut.result()
            except BrokenProcessPool:
                broken = True
                continue
            except Exception as e:  # pickling and the like: the case, not the sweep
                rec = error_record(task, "run", e)
            left.discard(task.case_id)
            on_done(rec)
    except BaseException:  # Ctrl-C (the workers ignore it): drop the queued cases, stop the running ones
        procs: dict[int, Any] = dict(getattr(pool, "_processes", None) or {})  # no public handle before 3.14
        pool.shutdown(wait=False, cancel_futures=True)  # (forgets its processes)
        for proc in procs.values():
            proc.terminate()
        raise
    pool.shutdown(wait=True)
    if broken and left:
        raise SweepInterrupted(f"a worker process died: {len(left)} case(s) left unfinished (rerun to resume)")
    return workers


def run_dask(tasks: Sequence[CaseTask], address: str, on_done: OnDone,
             on_start: Callable[[], None] | None = None) -> int:
    """Fly ``tasks`` on the Dask distributed scheduler at ``address``; the number of worker threads there."""
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_as_completed
    except ImportError:
        raise SweepSetupError("--scheduler needs dask.distributed: pip install 'qmhil[sweep]'") from None
    if not tasks:
        if on_start is not None:
            on_start()
        return 0
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as e:
        raise SweepSetupError(f"--scheduler {address}: cannot connect ({type(e).__name__}: {e})") from None
    with client:
        nthreads = int(sum(client.nthreads().values()))
        futs = {client.submit(run_case, t, pure=False, key=f"qmhil-sweep-{t.case_id}-{os.getpid()}"): t
                for t in tasks}
        if on_start is not None:
            on_start()
        for fut in dask_as_completed(list(futs)):
            task = futs[fut]
            try:
                rec = fut.result()
            except Exception as e:  # a lost worker, a pickling error: the case, not the sweep
                rec = error_record(task, "run", e)
            on_done(rec)
    return nthreads


# ---------------------------------------------------------------------------------------------- helpers
def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them (a worker would report it as the case's result
    and take the next case)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _record(task: CaseTask) -> dict[str, Any]:
    return {"case_id": task.case_id, "fingerprint": task.fingerprint, "axes": task.axes, "check": "n/a",
            "binding": "", "check_sentence": "", "outcome": None, "summary": None, "diverged_at_s": None,
            "flown_s": 0.0, "host": platform.node(), "pid": os.getpid()}


def _finish(rec: dict[str, Any], t0: float) -> dict[str, Any]:
    rec["wall_s"] = round(time.perf_counter() - t0, 3)
    return rec


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, bool | int | str):
        return x
    if hasattr(x, "tolist"):  # numpy scalars and arrays
        return _jsonable(x.tolist())
    return str(x)
