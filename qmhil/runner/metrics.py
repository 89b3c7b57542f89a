"""Run metrics (the fields of ``summary.json``), accumulated from ground truth and node outputs."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from qmhil.config import Scenario

__all__ = ["MetricsAccumulator", "SETTLE_S"]

SETTLE_S = 1.0  # force errors are "settled" this long after the start and after each new contact


class MetricsAccumulator:
    def __init__(self, sc: Scenario) -> None:
        self.n = len(sc.vehicles)
        self.t_pos: list[float] = []
        self.pos_err: list[float] = []
        self.f_err: list[list[tuple[float, float]]] = [[] for _ in range(self.n)]
        self.est_err: list[list[float]] = [[] for _ in range(self.n)]
        self.lpf_err: list[list[float]] = [[] for _ in range(self.n)]
        self.solve_us: list[float] = []
        self.infeasible = 0
        self.min_margin = math.inf
        self.new_contact_t: list[float] = []
        self._engaged = [True] * self.n
        self._env = False
        self.m_hat: list[float] = []
        self.slip_events = 0
        self.contact_losses = 0
        self.max_tilt = 0.0

    def on_supervisor(self, t_ns: int, ps: Any, ref: Any, alloc: Any, solve_us: float, sup_state: Any) -> None:
        t = t_ns * 1e-9
        self.t_pos.append(t)
        self.pos_err.append(float(np.linalg.norm(ps.object.p_W - ref.p_W)))
        self.solve_us.append(solve_us)
        if not alloc.feasible:
            self.infeasible += 1
        self.m_hat.append(float(sup_state.behavior.m_hat))

    def on_agent(self, t_ns: int, i: int, ps: Any, cmd: Any, out: Any) -> None:
        t = t_ns * 1e-9
        f_true = ps.contacts[i].f_e_W
        self.f_err[i].append((t, float(np.linalg.norm(f_true - cmd.f_e_d_W))))
        self.est_err[i].append(float(np.linalg.norm(out.f_hat_W - f_true)))
        self.lpf_err[i].append(float(np.linalg.norm(out.f_lpf_W - f_true)))

    def on_plant(self, ps: Any) -> None:
        t = ps.t_ns * 1e-9
        for i, c in enumerate(ps.contacts):
            if c.engaged:
                self.min_margin = min(self.min_margin, c.margin_N)
            if c.engaged and not self._engaged[i]:
                self.new_contact_t.append(t)
            self._engaged[i] = c.engaged
        if ps.env_in_contact and not self._env:
            self.new_contact_t.append(t)
        self._env = ps.env_in_contact
        self.slip_events = ps.slip_events
        self.contact_losses = ps.contact_losses

    def summary(self, duration_s: float, wall_s: float) -> dict[str, Any]:
        e = np.asarray(self.pos_err)
        t = np.asarray(self.t_pos)
        last5 = e[t >= t[-1] - 5.0] if len(t) else e
        f_rms, f_rms_settled, est_rms, lpf_rms = [], [], [], []
        for i in range(self.n):
            arr = np.asarray(self.f_err[i])
            tt, ee = arr[:, 0], arr[:, 1]
            mask = tt >= SETTLE_S
            for tc in self.new_contact_t:
                mask &= ~((tt >= tc) & (tt < tc + SETTLE_S))
            f_rms.append(_rms(ee))
            f_rms_settled.append(_rms(ee[mask]))
            est_rms.append(_rms(np.asarray(self.est_err[i])))
            lpf_rms.append(_rms(np.asarray(self.lpf_err[i])))
        solve = np.asarray(self.solve_us)
        return {
            "duration_s": round(duration_s, 9),
            "realtime_factor": round(duration_s / wall_s, 3) if wall_s > 0 else None,
            "object_pos_err_rms_m": _rms(e),
            "object_pos_err_rms_last5s_m": _rms(last5),
            "object_pos_err_max_m": float(e.max()) if len(e) else 0.0,
            "force_err_rms_n": f_rms,
            "force_err_rms_settled_n": f_rms_settled,
            "estimator_err_rms_n": est_rms,
            "lpf_baseline_err_rms_n": lpf_rms,
            "slip_events": int(self.slip_events),
            "contact_losses": int(self.contact_losses),
            "min_friction_margin": float(self.min_margin) if math.isfinite(self.min_margin) else None,
            "allocation_infeasible_ticks": int(self.infeasible),
            "allocation_solve_us_p50": float(np.percentile(solve, 50)) if len(solve) else None,
            "allocation_solve_us_p99": float(np.percentile(solve, 99)) if len(solve) else None,
            "new_contacts_s": [round(x, 6) for x in self.new_contact_t],
            "final_mass_estimate_kg": self.m_hat[-1] if self.m_hat else None,
        }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0
