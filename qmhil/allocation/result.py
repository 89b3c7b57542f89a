"""The result type and the interface shared by every contact-force allocator (paper III-B, eq. (9)-(10))."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["AllocationResult", "Allocator"]


@dataclass(frozen=True)
class AllocationResult:
    """Contact forces on the object, world frame (NED), newtons.

    When ``feasible`` is False the forces are still finite and still respect every per-contact constraint
    (friction cone, normal-force bounds); they are the best compromise found and miss the wrench by
    ``residual``. ``violated`` then names the constraint that makes the wrench unattainable.
    """

    forces_W: NDArray[np.float64]
    """(N, 3) force applied to the object at each contact, N. The agent's setpoint is ``-forces_W[i]``."""
    f_n: NDArray[np.float64]
    """(N,) normal components along the inward normals, N."""
    f_s: NDArray[np.float64]
    """(N, 2) tangential components along ``tangent_basis(n_i)``, N."""
    feasible: bool
    """True when the wrench is met and every constraint holds (within the solver tolerances)."""
    residual: float
    """``‖G f − [F; T]‖`` over the 6-vector (N and N·m mixed), i.e. the wrench error."""
    objective: float
    """``α_s ‖f_s‖² + α_n ‖f_n‖²`` of the returned forces, N²."""
    status: str
    """Short outcome: ``"optimal"``; ``"approximate"`` (feasible, inside the inscribed pyramids, optimality
    not certified); ``"inaccurate"`` (solver claimed success, the post-check disagreed);
    ``"infeasible"``; ``"max_iter"``; ``"numerical_error"``; ``"invalid_input"`` (non-finite data)."""
    violated: str | None
    """None when feasible, else ``"wrench"``, ``"friction_cone[i]"``, ``"normal_force_max[i]"`` or
    ``"normal_force_min[i]"``."""
    friction_margin: NDArray[np.float64]
    """(N,) ``μ f_n − ‖f_s‖`` with the true μ (no slip margin), N. Negative means slip."""
    iterations: int
    """Total solver iterations spent on this call (all refinement passes)."""


@runtime_checkable
class Allocator(Protocol):
    """Distributes a desired object wrench over a fixed number of point contacts.

    Implementations hold parameters (μ, weights, margins) and, optionally, a warm start; the problem
    data come in with every call. ``solve`` never raises for numerical trouble, only ``ValueError`` for
    malformed shapes.
    """

    @property
    def n_contacts(self) -> int:
        """Number of contacts N this allocator was built for."""
        ...

    def solve(
        self,
        wrench_W: ArrayLike,
        contact_points_W: ArrayLike,
        normals_W: ArrayLike,
        com_W: ArrayLike,
        fn_max: ArrayLike | None = None,
    ) -> AllocationResult:
        """Distribute ``wrench_W = [F; T]`` (6,) over the contacts at ``contact_points_W`` (N, 3) with
        inward unit normals ``normals_W`` (N, 3), torques about ``com_W`` (3,), optional per-contact
        upper bound ``fn_max`` (N,) on the normal force."""
        ...

    def reset(self) -> None:
        """Forget any warm start."""
        ...
