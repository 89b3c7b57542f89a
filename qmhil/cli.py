"""The ``qmhil`` command line. Argument parsing lives here; every subcommand calls a typed ``main``."""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from qmhil import __version__
from qmhil.config import ConfigError, load_scenario, scenario_to_dict

__all__ = ["main", "run_main"]


def _parse_set(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item}: expected KEY=VALUE (VALUE in TOML/JSON syntax)")
        key, raw = item.split("=", 1)
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def _git_revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False,
                              cwd=Path(__file__).parent, timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_main(scenario: str, out: str | None = None, duration_s: float | None = None, seed: int | None = None,
             overrides: dict[str, Any] | None = None, quiet: bool = False, force: bool = False) -> int:
    """``qmhil run``: the whole team in one process on a simulated clock, after ``qmhil check`` accepts it
    (refused: summary.json with outcome "refused", exit 3; ``force`` flies anyway)."""
    import numpy as np
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from qmhil.procs.recorder import readback_metadata
    from qmhil.recording import McapRecorder, recording_metadata
    from qmhil.runner.inprocess import run_scenario

    ov = dict(overrides or {})
    if seed is not None:
        ov["random_seed"] = seed
    sc = load_scenario(scenario, ov)
    out_dir = Path(out or f"runs/{sc.name}")
    out_dir.mkdir(parents=True, exist_ok=True)
    from qmhil.check.cli import EXIT_REFUSED, preflight, refused_summary

    if not (report := preflight(sc, force)).accepted and not force:
        refused_summary(sc, report, out_dir)
        return EXIT_REFUSED
    err = Console(stderr=True)
    total = sc.duration_s if duration_s is None else duration_s
    meta = {
        "scenario": {"toml_as_loaded": json.dumps(scenario_to_dict(sc))},
        "qmhil": {"version": __version__, "git_revision": _git_revision(), "runner": "inprocess"},
        "host": {"hostname": platform.node(), "python": platform.python_version(), "clock": "simulated, ns from 0"},
        **recording_metadata(sc),
    }
    with McapRecorder(out_dir / "run.mcap", meta) as rec, Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"),
        TimeElapsedColumn(), console=err, disable=quiet or not err.is_terminal,
    ) as prog:
        task = prog.add_task(sc.name, total=total)
        # a diverging loop overflows on its way to the runner's sanity check, which stops it with one line:
        # numpy's overflow warnings on the way there are noise
        with np.errstate(over="ignore", invalid="ignore"):
            result = run_scenario(sc, duration_s=duration_s, progress=lambda t: prog.update(task, completed=t),
                                  sink=rec.write)
        prog.update(task, completed=total)
        if result.autopilot_readback:
            rec.add_metadata("autopilot.readback", readback_metadata(result.autopilot_readback))
    summary = {"scenario": sc.name, "seed": sc.random_seed, **result.summary}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:
        print(json.dumps(summary, indent=2))
    if result.diverged_at_s is not None:
        print(f"qmhil: {sc.name}: the closed loop diverged at t = {result.diverged_at_s:.3f} s (non-finite "
              f"plant state); the run stopped there, {out_dir}/summary.json and run.mcap cover it",
              file=sys.stderr)
        return 1
    return 0


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qmhil", description="Cooperative quadrotor-manipulator HIL bridge")
    p.add_argument("--version", action="version", version=f"qmhil {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario in one process on a simulated clock")
    r.add_argument("scenario", help="scenario TOML file (configs/*.toml)")
    r.add_argument("--out", help="output directory (default runs/<scenario name>)")
    r.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    r.add_argument("--seed", type=int, help="override the scenario's random_seed")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set behavior.adapt=false")
    r.add_argument("--quiet", action="store_true", help="no progress display, no summary print")
    r.add_argument("--force", action="store_true", help="fly even when `qmhil check` refuses the scenario")
    _add_check_command(sub)
    b = sub.add_parser("bench", help="benchmarks (medians and p99s against their references)")
    b.add_argument("what", choices=["allocation", "run", "log", "sitl"])
    b.add_argument("rest", nargs=argparse.REMAINDER)
    _add_log_commands(sub)
    _add_process_commands(sub)
    _add_sweep_command(sub)
    _add_keys_commands(sub)
    return p


# ---------------------------------------------------------------------------------------------- sweep
def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _add_sweep_command(sub: Any) -> None:
    """``qmhil sweep GRID.toml``: an envelope sweep (qmhil/sweep, docs/envelope.md)."""
    sw = sub.add_parser("sweep", help="fly a grid of scenario variants (resumable) → results.csv, heat maps, report")
    sw.add_argument("grid", help="grid TOML file (configs/envelope.toml)")
    sw.add_argument("--workers", type=_positive_int, help="local worker processes (default: os.cpu_count())")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask distributed scheduler instead "
                    "(e.g. tcp://10.0.0.5:8786; needs the 'sweep' extra)")
    sw.add_argument("--out", help="output directory (default runs/sweep/<grid name>)")
    sw.add_argument("--rerun-errors", action="store_true", help="fly again the cases recorded as errors")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")


def _sweep_main(args: argparse.Namespace) -> int:
    from qmhil.sweep.main import sweep_main

    return sweep_main(args.grid, workers=args.workers, scheduler=args.scheduler, out=args.out,
                      rerun_errors=args.rerun_errors, quiet=args.quiet)


def _add_check_command(sub: Any) -> None:
    """``qmhil check SCENARIO``: the pre-flight limits (thrust, torques, friction, stability) as a table."""
    c = sub.add_parser("check", help="refuse before flight a scenario the team cannot hold (exit 0 / 3)")
    c.add_argument("scenario", help="scenario TOML file (configs/*.toml)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set object.mass_kg=0.6")
    c.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")


# ---------------------------------------------------------------------------------------------- keys
_DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "configs" / "transport.toml"


def _add_keys_commands(sub: Any) -> None:
    """``qmhil keys init [DIR]``: the team's MAVLink signing keys and Zenoh credentials (docs/security.md)."""
    k = sub.add_parser("keys", help="MAVLink signing keys and Zenoh credentials of a team (docs/security.md)")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    ki = ksub.add_parser("init", help="make (or complete) a team's keys; existing ones are kept unless --force")
    ki.add_argument("dir", nargs="?", help="keys directory (default: the scenario's security.keys_dir, i.e. "
                                           "$QMHIL_KEYS_DIR/<team> or ~/.config/qmhil/keys/<team>)")
    ki.add_argument("--scenario", help="take the team name and vehicle count from this scenario "
                                       "(default: configs/transport.toml, the `make sitl` run)")
    ki.add_argument("--team", help="team name (overrides the scenario's)")
    ki.add_argument("--vehicles", type=int, help="number of vehicles (overrides the scenario's)")
    ki.add_argument("--force", action="store_true", help="replace existing keys and passwords")


def _keys_main(args: argparse.Namespace) -> int:
    from qmhil.security.keys import init_keys, keys_dir_for

    team, n, keys_dir = args.team, args.vehicles, ""
    if team is None or n is None or args.dir is None:
        sc = load_scenario(args.scenario or _DEFAULT_SCENARIO)
        team = team if team is not None else sc.team.name
        n = n if n is not None else len(sc.vehicles)
        keys_dir = sc.security.keys_dir
    path = Path(args.dir).expanduser().absolute() if args.dir else keys_dir_for(keys_dir, team)
    rep = init_keys(path, team, n, force=args.force)
    print(f"qmhil keys: team {team!r}, {n} vehicles, in {rep.path}")
    print(f"  created {len(rep.created)} secrets, kept {len(rep.kept)}, wrote {len(rep.written)} files"
          + (f", tightened the mode of {len(rep.tightened)}" if rep.tightened else ""))
    for what in rep.created:
        print(f"  + {what}")
    return 0


# ---------------------------------------------------------------------------------------------- processes
_PROCESS_COMMANDS = ("router", "supervisor", "agent", "plant", "record", "sitl")


def _add_process_commands(sub: Any) -> None:
    """The team as OS processes (DESIGN §1): one subcommand per process, and ``sitl`` to run them all."""

    def common(name: str, help_text: str) -> argparse.ArgumentParser:
        c: argparse.ArgumentParser = sub.add_parser(name, help=help_text)
        c.add_argument("scenario", help="scenario TOML file (configs/*.toml)")
        c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a scenario field, e.g. --set network.zenoh_router_endpoint=tcp/10.0.0.1:7447")
        return c

    r = common("router", "Zenoh router (zenoh-python in router mode) on the scenario's endpoint")
    r.add_argument("--listen", help="endpoint to listen on (default: network.zenoh_router_endpoint)")
    r.add_argument("--lease-ms", type=int, help="Zenoh link lease, ms (silent-peer detection time)")
    connect_help = "Zenoh endpoint to connect to (default: network.zenoh_router_endpoint)"
    s = common("supervisor", "object behaviour and force distribution for the team")
    s.add_argument("--connect", help=connect_help)
    a = common("agent", "one vehicle's companion computer: force estimate, admittance, QM control, MAVLink")
    a.add_argument("--vehicle", type=int, required=True, help="vehicle index (0-based)")
    a.add_argument("--connect", help=connect_help)
    backend_help = ("the agent's autopilot link: pymavlink (our MAVLink endpoint, default) or mavsdk "
                    "(MAVSDK 4.x offboard attitude)")
    a.add_argument("--autopilot-backend", choices=("pymavlink", "mavsdk"), default="pymavlink", help=backend_help)
    pl = common("plant", "SITL physics behind PX4's simulator interface (TCP 4560+i), devices on Zenoh")
    pl.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    pl.add_argument("--duration", type=float, help="stop after this much scenario time (default: run until stopped)")
    pl.add_argument("--connect", help=connect_help)
    pl.add_argument("--no-node-lockstep", action="store_true",
                    help="do not wait for the supervisor's and agents' answers at each instant (free-running nodes)")
    pl.add_argument("--node-lag", type=_non_negative_int, default=0, metavar="N",
                    help="node lockstep with N of each node's periods of lag: at an instant, wait for the answers "
                         "to the instant N periods before (default 0: to this instant)")
    rc = common("record", "record every bus message of the team into one MCAP file")
    rc.add_argument("--out", required=True, help="MCAP file to write")
    rc.add_argument("--duration", type=float, help="the run's requested scenario duration, s (metadata only)")
    rc.add_argument("--connect", help=connect_help)
    st = common("sitl", "run the team as OS processes (router, plant, mocks, agents, supervisor, recorder)")
    st.add_argument("--out", help="output directory (default runs/<scenario name>-sitl)")
    st.add_argument("--duration", type=float, help="scenario seconds after the release (default: the scenario's)")
    st.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    st.add_argument("--quiet", action="store_true", help="no live display, no summary print")
    st.add_argument("--no-node-lockstep", action="store_true",
                    help="supervisor and agents free-run against the paced clock (the plant waits for autopilots only)")
    st.add_argument("--node-lag", type=_non_negative_int, default=0, metavar="N",
                    help="node lockstep with N periods of lag (passed to the plant; default 0)")
    st.add_argument("--autopilot-backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                    help=backend_help + "; passed to every agent")
    st.add_argument("--force", action="store_true", help="fly even when `qmhil check` refuses the scenario")


def _dispatch_process(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, _parse_set(args.set))
    if args.command == "router":
        from qmhil.procs import router

        return router.main(sc, endpoint=args.listen, lease_ms=args.lease_ms)
    if args.command == "supervisor":
        from qmhil.procs import supervisor

        return supervisor.main(sc, endpoint=args.connect)
    if args.command == "agent":
        from qmhil.procs import agent

        return agent.main(sc, args.vehicle, endpoint=args.connect, autopilot_backend=args.autopilot_backend)
    if args.command == "plant":
        from qmhil.procs import plant

        return plant.main(sc, speed=args.speed, duration_s=args.duration, endpoint=args.connect,
                          node_lockstep=not args.no_node_lockstep, node_lag=args.node_lag)
    if args.command == "record":
        from qmhil.procs import recorder

        return recorder.main(sc, args.out, endpoint=args.connect, duration_s=args.duration)
    if args.command == "sitl":
        from qmhil.check.cli import EXIT_REFUSED, preflight, refused_summary
        from qmhil.sitl import orchestrator

        if not (report := preflight(sc, args.force)).accepted and not args.force:
            refused_summary(sc, report, Path(args.out or f"runs/{sc.name}-sitl"))
            return EXIT_REFUSED

        return orchestrator.main(sc, set_args=args.set, out=args.out, duration_s=args.duration, speed=args.speed,
                                 quiet=args.quiet, node_lockstep=not args.no_node_lockstep, node_lag=args.node_lag,
                                 autopilot_backend=args.autopilot_backend)
    raise AssertionError(args.command)


def _add_log_commands(sub: Any) -> None:
    """``qmhil log {info,summary,plot,export} FILE``: review a recording."""
    lg = sub.add_parser("log", help="review a recording (run.mcap): info, summary, plot, export")
    lsub = lg.add_subparsers(dest="log_command", required=True)
    li = lsub.add_parser("info", help="duration, channels (schema, count, rate, gaps), closed cleanly or not")
    li.add_argument("file")
    li.add_argument("--json", action="store_true", help="print JSON instead of tables")
    ls = lsub.add_parser("summary", help="the run's metrics recomputed from the recording (summary.json keys)")
    ls.add_argument("file")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    lp = lsub.add_parser("plot", help="PNG figures (object tracking, contact forces, margins, setpoints, ...)")
    lp.add_argument("file")
    lp.add_argument("--out", help="output directory (default: figures/ next to FILE)")
    le = lsub.add_parser("export", help="one channel to CSV (nested fields flattened: v_0, v_1, ...)")
    le.add_argument("file")
    le.add_argument("--topic", required=True, help="channel topic, e.g. /vehicle/0/status")
    le.add_argument("--csv", help="output file (default: stdout)")


def _log_main(args: argparse.Namespace) -> int:
    """Dispatch ``qmhil log``; a file that is not MCAP (or unreadable) is one line on stderr and exit 2."""
    from qmhil.log import LogError, NotMcapError

    try:
        if args.log_command == "info":
            from qmhil.log.info import info_main

            return info_main(args.file, args.json)
        if args.log_command == "summary":
            from qmhil.log.summary import summary_main

            return summary_main(args.file, args.json)
        if args.log_command == "plot":
            from qmhil.log.plot import plot_main

            return plot_main(args.file, args.out)
        if args.log_command == "export":
            from qmhil.log.export import export_main

            return export_main(args.file, args.topic, args.csv)
    except NotMcapError as e:
        print(f"qmhil: {args.file}: not an MCAP file ({e})", file=sys.stderr)
        return 2
    except FileNotFoundError:
        print(f"qmhil: {args.file}: no such file", file=sys.stderr)
        return 2
    except (LogError, OSError) as e:
        print(f"qmhil: {args.file}: {e}", file=sys.stderr)
        return 2
    return 1


def main(argv: list[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    try:
        if args.command == "run":
            return run_main(args.scenario, args.out, args.duration, args.seed, _parse_set(args.set), args.quiet,
                            args.force)
        if args.command == "check":
            from qmhil.check.cli import check_main

            return check_main(args.scenario, _parse_set(args.set), args.json)
        if args.command == "log":
            return _log_main(args)
        if args.command == "bench":
            bench = importlib.import_module(f"qmhil.bench.{args.what}")
            return int(bench.main(args.rest) or 0)
        if args.command in _PROCESS_COMMANDS:
            return _dispatch_process(args)
        if args.command == "sweep":
            return _sweep_main(args)
        if args.command == "keys":
            return _keys_main(args)
    except ConfigError as e:
        print(f"qmhil: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qmhil: interrupted", file=sys.stderr)
        return 130
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
