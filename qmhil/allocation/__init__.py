"""Optimal contact-force distribution (paper III-B, eq. (9)-(10)).

Split a desired object wrench ``[F; T]`` over N point contacts, minimising ``α_s ‖f_s‖² + α_n ‖f_n‖²``
subject to the friction cones ``‖f_s,i‖ ≤ (1 − slip_margin) μ f_n,i`` and optional normal-force bounds.
:class:`PyramidAllocator` (OSQP, stateful, warm-started) is the production path;
:class:`SocpAllocator` (Clarabel, exact cones, set up per call) is the reference. Both return an
:class:`AllocationResult` and satisfy the :class:`Allocator` protocol.
"""

from qmhil.allocation.api import METHODS, distribute, make_allocator
from qmhil.allocation.grasp import contact_frames, grasp_matrix, local_wrench_matrix, tangent_basis
from qmhil.allocation.pyramid import PyramidAllocator, PyramidSettings
from qmhil.allocation.result import AllocationResult, Allocator
from qmhil.allocation.socp import SocpAllocator

__all__ = [
    "METHODS",
    "AllocationResult",
    "Allocator",
    "PyramidAllocator",
    "PyramidSettings",
    "SocpAllocator",
    "contact_frames",
    "distribute",
    "grasp_matrix",
    "local_wrench_matrix",
    "make_allocator",
    "tangent_basis",
]
