"""Grasp-stability limits derived from the vehicle, object and task (provisional; see docs/control.md).

A force-controlled point contact pressed with normal force f_n at distance r from the object's centre (the
distance from the centre to the contact's tangent plane; a sphere's radius) gives the object a rotational
stiffness of −f_n·r per contact: the object turns by δ, the contact point moves with it by r·δ, and a force
along a fixed direction through the moved point misses the centre by r·δ. The end-effector's closed-loop
tangential stiffness k_t restores k_t·r²·δ. Statically stable when, per contact,

    f_n < k_t · r / (1 + margin).

:func:`grasp_limits` evaluates the bound per vehicle for a scenario; ``qmhil check`` and the allocation use it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qmhil.config import Scenario

__all__ = ["GraspLimits", "STABILITY_MARGIN", "contact_radius_m", "grasp_limits"]

Arr = NDArray[np.float64]

STABILITY_MARGIN = 0.3
"""Relative margin kept between the squeeze and the bound k_t·r."""


@dataclass(frozen=True)
class GraspLimits:
    """Per vehicle (arrays of length N)."""

    r_contact_m: Arr  # centre to the contact's tangent plane
    k_t_N_per_m: Arr  # end-effector tangential stiffness (closed loop)
    fn_max_stable_N: Arr  # k_t·r / (1 + margin)


def contact_radius_m(sc: Scenario) -> Arr:
    """Distance from the object's centre to each contact's tangent plane, |c_i · n_i| (m)."""
    out = []
    for v in sc.vehicles:
        c = np.asarray(v.grasp_point_O_m, dtype=float)
        n = np.asarray(v.grasp_normal_O, dtype=float)
        out.append(abs(float(c @ n)) / float(np.linalg.norm(n)))
    return np.array(out)


def grasp_limits(sc: Scenario) -> GraspLimits:
    """The stability bound on each contact's normal force for scenario ``sc``."""
    from qmhil.model.qm import build_qm_model  # Pinocchio: only when asked

    r = contact_radius_m(sc)
    k_t = []
    for v in sc.vehicles:
        m_L = build_qm_model(v).mass_kg
        k_t.append(m_L * sc.agent.position_gain_per_s2)
    kt = np.array(k_t)
    return GraspLimits(r, kt, kt * r / (1.0 + STABILITY_MARGIN))
