"""``qmhil log plot FILE [--out DIR]``: PNG figures of a run (matplotlib, Agg), from one streaming pass.

* ``object_position.png``: true object position vs reference, per axis (NED);
* ``contact_forces.png``: per vehicle and axis, desired vs estimated (Kalman, LPF baseline) vs true
  contact force (the paper's Fig. 4/5 bottom panels);
* ``friction_margins.png``: μ f_n − |f_t| per grasp (100 Hz truth) and the smallest over grasps per tick;
* ``attitude_thrust.png``: per vehicle roll/pitch/yaw setpoint vs true attitude, and normalised thrust;
* ``loop_timing.png``: allocation solve-time histogram (p50/p99 marked);
* ``team_snapshots.png``: top-down strip (east right, north up) of object, bases, end-effectors and the
  world's blocks at six times (the paper's Fig. 4/5 top panels).

A SITL recording (``qmhil sitl``: metadata ``qmhil.runner = "sitl"``, topics under ``/qmhil/<team>/``) gives
the same figures from :func:`qmhil.sitl.summary.read_recording`'s series, on scenario time (0 at the plant's
release; the pre-roll is left out): the object and contacts from ``plant/truth``, the reference, the agents'
``vehicle/<i>/status`` (desired/estimated force, attitude and thrust setpoints), the attitude the autopilot
reported (``vehicle/<i>/mavlink/rx/ATTITUDE_QUATERNION``) beside the plant's, the supervisor's solve times and
``/tf``. A figure the recording has no data for is skipped with a note on stderr.

Every series is decimated as it is read (at most :data:`MAX_POINTS` points kept, evenly strided), so memory
stays bounded for long recordings.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from qmhil.log import LogError
from qmhil.log.summary import scenario_of
from qmhil.recording.reader import Recording

__all__ = ["MAX_POINTS", "Series", "plot", "plot_main"]

MAX_POINTS = 4000
N_SNAPSHOTS = 6


class Series:
    """Time series with bounded memory: keeps every ``stride``-th sample, doubling the stride when full."""

    def __init__(self, max_points: int = MAX_POINTS) -> None:
        self.max_points = max_points
        self.t: list[float] = []
        self.v: list[Any] = []
        self._stride = 1
        self._k = 0

    def add(self, t: float, value: Any) -> None:
        k = self._k
        self._k += 1
        if k % self._stride:
            return
        self.t.append(t)
        self.v.append(value)
        if len(self.t) >= 2 * self.max_points:
            self.t = self.t[::2]
            self.v = self.v[::2]
            self._stride *= 2

    def array(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.t, float), np.asarray(self.v, dtype=float)

    def __len__(self) -> int:
        return len(self.t)


def plot(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write the figures for the recording at ``path`` into ``out_dir``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    sitl = Recording(path).metadata().get("qmhil", {}).get("runner") == "sitl"
    d = _collect_sitl(path) if sitl else _collect(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fn in (("object_position", _fig_object), ("contact_forces", _fig_forces),
                     ("friction_margins", _fig_margins), ("attitude_thrust", _fig_attitude),
                     ("loop_timing", _fig_timing), ("team_snapshots", _fig_snapshots)):
        fig = fn(d)
        if fig is None:
            if sitl:
                print(f"qmhil log plot: {name}.png skipped (no data for it in this recording)", file=sys.stderr)
            continue
        p = out / f"{name}.png"
        fig.savefig(p, dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
        written.append(p)
    if not written:
        if sitl:
            raise LogError("nothing to plot (no samples after the plant's release in this SITL recording)")
        raise LogError("nothing to plot (no qmhil run topics in this recording)")
    return written


def plot_main(path: str, out_dir: str | None = None) -> int:
    out = Path(out_dir) if out_dir else Path(path).resolve().parent / "figures"
    for p in plot(path, out):
        print(p)
    return 0


# ---------------------------------------------------------------------------------------------- reading
class _Data:
    def __init__(self) -> None:
        self.title = ""
        self.names: list[str] = []
        self.blocks: list[tuple[list[float], list[float]]] = []  # (centre, half extents), world NED
        self.obj = Series()
        self.ref = Series()
        self.f_true: dict[int, Series] = {}
        self.status: dict[int, Series] = {}  # f_d, f_hat, f_lpf, rpy_d, thrust
        self.telemetry: dict[int, Series] = {}  # rpy the autopilot reported (SITL: ATTITUDE_QUATERNION)
        self.truth: Series = Series()  # per vehicle rpy and margins
        self.margin_min = Series()
        self.solve_us: list[float] = []
        self.frames = Series(max_points=400)
        self._frame_t: int | None = None
        self._frame_pub = 0
        self._frame: dict[str, list[float]] = {}

    def flush_frame(self) -> None:
        if self._frame_t is not None and self._frame:
            self.frames.add(self._frame_t * 1e-9, self._frame)
        self._frame_t, self._frame = None, {}


def _collect(path: str | Path) -> _Data:
    rec = Recording(path)
    d = _Data()
    solve = Series(max_points=200_000)
    for m in rec.messages():
        topic = m.topic
        t = m.publish_time_ns * 1e-9
        if topic == "/tf":
            if m.log_time_ns != d._frame_t:
                d.flush_frame()
                d._frame_t = m.log_time_ns
            p = m.decoded()
            tr = p["translation"]
            d._frame[p["child_frame_id"]] = [tr["x"], tr["y"], tr["z"]]
            continue
        if topic == "/scene":
            continue
        if topic == "/truth/object":
            d.obj.add(t, m.decoded()["p_W"])
        elif topic == "/object/reference":
            d.ref.add(t, m.decoded()["p_W"])
        elif topic == "/truth/contacts":
            for i, f in enumerate(m.decoded()["f_e_W"]):
                d.f_true.setdefault(i, Series()).add(t, f)
        elif topic.startswith("/vehicle/") and topic.endswith("/status"):
            i = int(topic.split("/")[2])
            p = m.decoded()
            d.status.setdefault(i, Series()).add(
                t, [*p["f_d_W"], *p["f_hat_W"], *p["f_lpf_W"], *_rpy_of_quat(p["q_d"]), p["thrust_norm"]])
        elif topic == "/plant/truth":
            p = m.decoded()
            row: list[Any] = []
            for v in p["vehicles"]:
                q = v["q"]
                row += [q[5], q[4], q[3]]  # configuration is [p; yaw, pitch, roll; θ]
            row += [c["margin_N"] if c["engaged"] else None for c in p["contacts"]]
            d.truth.add(t, row)
        elif topic == "/truth/tick":
            d.margin_min.add(t, m.decoded()["margin_min_N"])
        elif topic == "/supervisor/allocation":
            solve.add(t, m.decoded()["solve_us"])
    d.flush_frame()
    d.solve_us = [x for x in solve.v if x is not None]
    _scenario_into(d, rec.scan.metadata, path)
    return d


def _collect_sitl(path: str | Path) -> _Data:
    """:class:`_Data` from a SITL recording: :func:`qmhil.sitl.summary.read_recording`'s messages, plus
    ``/tf`` and the received ATTITUDE_QUATERNION of each vehicle from the same pass."""
    from qmhil.sitl.summary import read_recording

    d = _Data()
    tf: list[tuple[int, int, str, list[float]]] = []  # (log time, publish time, child frame, translation)
    att: dict[int, list[tuple[int, list[float]]]] = {}

    def other(m: Any) -> None:
        topic = m.topic
        if topic == "/tf":
            p = m.decoded()
            tr = p["translation"]
            tf.append((m.log_time_ns, m.publish_time_ns, p["child_frame_id"], [tr["x"], tr["y"], tr["z"]]))
            return
        parts = topic.strip("/").split("/")
        if len(parts) == 7 and parts[0] == "qmhil" and parts[2] == "vehicle" and parts[3].isdigit() \
                and parts[4:] == ["mavlink", "rx", "ATTITUDE_QUATERNION"]:
            p = m.decoded()
            if p.get("t_ns"):  # 0: received before the agent had the shared clock
                att.setdefault(int(parts[3]), []).append((p["t_ns"], [p["q1"], p["q2"], p["q3"], p["q4"]]))

    rec = read_recording(path, on_other=other)
    run = [m for m in rec.truth if m["phase"] == "run"]
    t0 = run[0]["t_ns"] - run[0]["t_run_ns"] if run else 0  # the release on the shared clock

    def ts(t_ns: int) -> float | None:
        return (t_ns - t0) * 1e-9 if run and t_ns >= t0 else None

    for m in sorted(run, key=lambda m: m["t_ns"]):
        t = m["t_run_ns"] * 1e-9
        d.obj.add(t, m["object_p_W"])
        for i, f in enumerate(m["contact_f_e_W"]):
            d.f_true.setdefault(i, Series()).add(t, f)
        row: list[Any] = []
        for q in m.get("vehicle_q") or ():
            row += [q[5], q[4], q[3]]  # configuration is [p; yaw, pitch, roll; θ]
        row += [mg if en else None for mg, en in zip(m["contact_margin_N"], m["contact_engaged"], strict=True)]
        d.truth.add(t, row)
    for r in sorted(rec.reference, key=lambda m: m["t_ns"]):
        if (t := ts(r["t_ns"])) is not None:
            d.ref.add(t, r["p_W"])
    for i, msgs in sorted(rec.status.items()):
        for p in msgs:
            if (t := ts(p["t_ns"])) is not None:
                d.status.setdefault(i, Series()).add(
                    t, [*p["f_d_W"], *p["f_hat_W"], *p["f_lpf_W"], *_rpy_of_quat(p["q_d_WB"]), p["thrust_norm"]])
    for i, samples in sorted(att.items()):
        for t_ns, q in sorted(samples, key=lambda x: x[0]):
            if (t := ts(t_ns)) is not None:
                d.telemetry.setdefault(i, Series()).add(t, _rpy_of_quat(q))
    d.solve_us = [a["solve_us"] for a in rec.allocation
                  if ts(a["t_ns"]) is not None and a.get("solve_us") is not None]
    for log_ns, pub_ns, child, xyz in tf:  # the recorder writes one transform per frame, a batch per log time
        if log_ns != d._frame_t:
            if d._frame_t is not None and d._frame and (t := ts(d._frame_pub)) is not None:
                d.frames.add(t, d._frame)
            d._frame_t, d._frame, d._frame_pub = log_ns, {}, pub_ns
        d._frame[child] = xyz
    if d._frame_t is not None and d._frame and (t := ts(d._frame_pub)) is not None:
        d.frames.add(t, d._frame)
    _scenario_into(d, Recording(path).metadata(), path)
    return d


def _scenario_into(d: _Data, metadata: dict[str, dict[str, str]], path: str | Path) -> None:
    sc = scenario_of(metadata)
    d.names = [v.get("name", f"qm{i}") for i, v in enumerate(sc.get("vehicles", ()))]
    d.blocks = [(b["center_W_m"], b["half_extents_m"]) for b in sc.get("environment", {}).get("blocks", ())
                if "center_W_m" in b and "half_extents_m" in b]
    d.title = f"{sc.get('name', Path(path).stem)} (seed {sc.get('random_seed', '?')})"


def _rpy_of_quat(q: Sequence[float | None]) -> list[float]:
    if any(x is None for x in q):
        return [math.nan] * 3
    w, x, y, z = (float(c) for c in q)  # type: ignore[arg-type]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return [roll, pitch, yaw]


def _first_finite(x: np.ndarray) -> float | None:
    f = x[np.isfinite(x)]
    return float(f[0]) if len(f) else None


def _wrap_near(angle: np.ndarray, ref: float | None) -> np.ndarray:
    """Angles within ±π of ``ref`` (no ±180° jumps for a vehicle facing south)."""
    if ref is None:
        return angle
    return (angle - ref + math.pi) % (2 * math.pi) - math.pi + ref


def _name(d: _Data, i: int) -> str:
    return d.names[i] if i < len(d.names) else f"vehicle {i}"


# ---------------------------------------------------------------------------------------------- figures
def _fig_object(d: _Data) -> Any:
    if not len(d.obj):
        return None
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t, p = d.obj.array()
    tr, r = d.ref.array()
    for k, ax in enumerate(axs):
        ax.plot(t, p[:, k], label="true")
        if len(tr):
            ax.plot(tr, r[:, k], "--", label="reference")
        ax.set_ylabel(f"{'xyz'[k]} (NED) [m]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best")
    axs[0].set_title(f"{d.title}: object position vs reference")
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _fig_forces(d: _Data) -> Any:
    if not d.status:
        return None
    import matplotlib.pyplot as plt

    n = max(d.status) + 1
    fig, axs = plt.subplots(n, 3, figsize=(12, 2.4 * n + 0.8), sharex=True, squeeze=False)
    for i in range(n):
        s = d.status.get(i)
        ts, v = s.array() if s is not None else (np.zeros(0), np.zeros((0, 13)))
        ft = d.f_true.get(i)
        tt, f = ft.array() if ft is not None else (np.zeros(0), np.zeros((0, 3)))
        for k in range(3):
            ax = axs[i, k]
            if len(tt):
                ax.plot(tt, f[:, k], color="k", lw=1.0, label="true")
            if len(ts):
                ax.plot(ts, v[:, k], "--", color="tab:red", label="desired")
                ax.plot(ts, v[:, 3 + k], color="tab:blue", lw=0.8, label="estimate (KF)")
                ax.plot(ts, v[:, 6 + k], color="tab:green", lw=0.8, alpha=0.7, label="LPF baseline")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"f_e,{'xyz'[k]} [N]")
            if k == 0:
                ax.set_ylabel(_name(d, i))
    axs[0, 0].legend(loc="best", fontsize=7)
    for ax in axs[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{d.title}: contact force on each end-effector (world NED)")
    fig.tight_layout()
    return fig


def _fig_margins(d: _Data) -> Any:
    if not len(d.truth) and not len(d.margin_min):
        return None
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    n = len(d.status) or len(d.names)
    if len(d.truth):
        t, v = d.truth.array()
        for i in range(v.shape[1] - 3 * n):
            ax.plot(t, v[:, 3 * n + i], lw=1.0, label=_name(d, i))
    if len(d.margin_min):
        t, m = d.margin_min.array()
        ax.plot(t, m, color="k", lw=0.6, alpha=0.5, label="min over grasps (every tick)")
    ax.axhline(0.0, color="r", lw=0.8)
    ax.set_ylabel("μ f_n − |f_t| [N]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"{d.title}: friction-cone margins (gaps: grasp disengaged)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def _fig_attitude(d: _Data) -> Any:
    if not d.status:
        return None
    import matplotlib.pyplot as plt

    n = max(d.status) + 1
    fig, axs = plt.subplots(n, 4, figsize=(14, 2.4 * n + 0.8), sharex=True, squeeze=False)
    tt, tv = d.truth.array() if len(d.truth) else (np.zeros(0), np.zeros((0, 3 * n)))
    for i in range(n):
        s = d.status.get(i)
        ts, v = s.array() if s is not None else (np.zeros(0), np.zeros((0, 13)))
        for k, label in enumerate(("roll", "pitch", "yaw")):
            ax = axs[i, k]
            ref = _first_finite(tv[:, 3 * i + k]) if len(tt) and tv.shape[1] >= 3 * (i + 1) else None
            if len(ts):
                ax.plot(ts, np.degrees(_wrap_near(v[:, 9 + k], ref)), "--", color="tab:red", label="setpoint")
            if ref is not None:
                ax.plot(tt, np.degrees(_wrap_near(tv[:, 3 * i + k], ref)), color="k", lw=0.9, label="true")
            tel = d.telemetry.get(i)
            if tel is not None and len(tel):
                tm, vm = tel.array()
                ax.plot(tm, np.degrees(_wrap_near(vm[:, k], ref)), color="tab:cyan", lw=0.8,
                        label="autopilot telemetry")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"{label} [deg]")
            if k == 0:
                ax.set_ylabel(_name(d, i))
        ax = axs[i, 3]
        if len(ts):
            ax.plot(ts, v[:, 12], color="tab:purple")
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_title("thrust setpoint [0..1]")
    axs[0, 0].legend(loc="best", fontsize=7)
    for ax in axs[-1]:
        ax.set_xlabel("t [s]")
    tel_note = " and autopilot telemetry" if d.telemetry else ""
    fig.suptitle(f"{d.title}: attitude and thrust setpoints vs truth{tel_note}")
    fig.tight_layout()
    return fig


def _fig_timing(d: _Data) -> Any:
    if not d.solve_us:
        return None
    import matplotlib.pyplot as plt

    x = np.asarray(d.solve_us, float)
    fig, ax = plt.subplots(figsize=(8, 4))
    hi = float(np.percentile(x, 99.9))
    ax.hist(np.clip(x, 0, hi), bins=80, color="tab:blue", alpha=0.8)
    for q, style in ((50, "--"), (99, ":")):
        v = float(np.percentile(x, q))
        ax.axvline(v, color="k", ls=style, label=f"p{q} = {v:.0f} µs")
    ax.set_xlabel("allocation solve time [µs] (clipped at p99.9)")
    ax.set_ylabel("supervisor ticks")
    ax.set_title(f"{d.title}: loop timing (allocation solve)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _fig_snapshots(d: _Data) -> Any:
    if not len(d.frames):
        return None
    import matplotlib.pyplot as plt

    times, frames = d.frames.t, d.frames.v
    idx = sorted({int(round(k)) for k in np.linspace(0, len(times) - 1, min(N_SNAPSHOTS, len(times)))})
    pts = [p for f in frames for p in f.values() if all(c is not None for c in p)]
    if not pts:
        return None
    a = np.asarray(pts, float)
    cx, cy = float(np.median(a[:, 1])), float(np.median(a[:, 0]))
    half = max(0.5, float(np.max(np.abs(a[:, 1] - cx))), float(np.max(np.abs(a[:, 0] - cy)))) + 0.2
    fig, axs = plt.subplots(1, len(idx), figsize=(2.6 * len(idx), 3.0), squeeze=False)
    from matplotlib.patches import Rectangle

    for ax, k in zip(axs[0], idx, strict=True):
        for c, h in d.blocks:
            ax.add_patch(Rectangle((c[1] - h[1], c[0] - h[0]), 2 * h[1], 2 * h[0], color="0.15", alpha=0.8))
        f = frames[k]
        o = f.get("object")
        bases = {c.split("/")[0]: p for c, p in f.items() if c.endswith("/base")}
        for name, pb in bases.items():
            pe = f.get(f"{name}/ee")
            if pe is not None and None not in pb and None not in pe:
                ax.plot([pb[1], pe[1]], [pb[0], pe[0]], color="0.5", lw=1.5)
            if None not in pb:
                ax.plot(pb[1], pb[0], "s", color="tab:blue", ms=7)
        if o is not None and None not in o:
            ax.plot(o[1], o[0], "o", color="tab:orange", ms=10)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_aspect("equal")
        ax.set_title(f"t = {times[k]:.1f} s", fontsize=9)
        ax.set_xlabel("east [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("north [m]", fontsize=8)
    fig.suptitle(f"{d.title}: team from above (object ●, bases ■, arms; world blocks dark)")
    fig.tight_layout()
    return fig
