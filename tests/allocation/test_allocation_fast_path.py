"""The allocator's fast path (dual Newton from the last tick's multipliers) gives the full path's answer."""

from __future__ import annotations

import numpy as np
import pytest
from alloc_helpers import check_result, ring_grasp, weight_wrench

from qmhil.allocation import PyramidAllocator, PyramidSettings, SocpAllocator
from qmhil.allocation.scenarios import grasp_sequence


@pytest.mark.parametrize(
    ("n_contacts", "alpha_s", "alpha_n", "slip_margin", "fn_min", "bounded"),
    [
        (3, 1.0, 1.0, 0.0, 0.0, False),
        (3, 1.0, 0.2, 0.3, 1.0, True),
        (6, 0.5, 2.0, 0.1, 0.0, True),
        (12, 1.0, 0.5, 0.0, 0.5, False),
    ],
)
def test_fast_path_equals_full_path_on_slowly_varying_wrenches(
    n_contacts: int, alpha_s: float, alpha_n: float, slip_margin: float, fn_min: float, bounded: bool
) -> None:
    rng = np.random.default_rng(7 + n_contacts)
    sequence = grasp_sequence(rng, n_contacts, 200, rotation_step=0.01, wrench_step=0.01)
    mu = sequence[0].mu
    scale0 = float(np.linalg.norm(sequence[0].wrench_W[0:3]))
    fn_max = np.full(n_contacts, 2.0 * scale0 / n_contacts) if bounded else None
    fast = PyramidAllocator(n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min)
    full = PyramidAllocator(
        n_contacts, mu, alpha_s, alpha_n, slip_margin, fn_min, settings=PyramidSettings(fast_path=False)
    )
    mu_eff = (1.0 - slip_margin) * mu
    for k, problem in enumerate(sequence):
        args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W, fn_max)
        a = fast.solve(*args)
        b = full.solve(*args)
        check_result(a, n_contacts, mu)
        assert a.feasible == b.feasible, k
        if not a.feasible:
            continue
        scale = float(np.linalg.norm(problem.wrench_W))
        np.testing.assert_allclose(a.forces_W, b.forces_W, atol=1e-6 * scale)
        assert a.objective == pytest.approx(b.objective, rel=1e-7)
        if fast.last_path == "fast":
            # Exactly inside the (shrunk) cones and the bounds, not only within a solver tolerance.
            assert np.all(np.linalg.norm(a.f_s, axis=1) <= mu_eff * a.f_n + 1e-9 * scale)
            assert np.all(a.f_n >= fn_min - 1e-9 * scale)
            if fn_max is not None:
                assert np.all(a.f_n <= fn_max + 1e-9 * scale)
            assert a.residual <= 1e-7 * scale
    counts = fast.path_counts
    assert counts["fast"] >= 0.9 * len(sequence), counts  # the fast path really answers the ticks
    assert full.path_counts["fast"] == 0


def test_fast_path_optimum_matches_the_exact_socp() -> None:
    rng = np.random.default_rng(3)
    sequence = grasp_sequence(rng, 4, 60)
    mu = sequence[0].mu
    allocator = PyramidAllocator(4, mu, 1.0, 0.3)
    exact = SocpAllocator(4, mu, 1.0, 0.3)
    for problem in sequence:
        args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W)
        ours = allocator.solve(*args)
        reference = exact.solve(*args)
        assert ours.feasible and reference.feasible
        assert allocator.last_path == "fast"
        assert ours.objective <= reference.objective * (1.0 + 1e-7)
        assert ours.objective >= reference.objective * (1.0 - 1e-6)


def test_infeasible_tick_falls_back_and_the_fast_path_resumes() -> None:
    p, n, c = ring_grasp(3)
    allocator = PyramidAllocator(3, 0.5, 1.0, 1.0)
    assert allocator.solve(weight_wrench(1.0), p, n, c).feasible
    assert allocator.last_path == "fast"
    # Normal forces capped far below what the cones need to hold the weight: infeasible (the dual is
    # unbounded, Newton cannot converge), answered by the full path.
    blocked = allocator.solve(weight_wrench(1.0), p, n, c, fn_max=np.full(3, 0.1))
    assert not blocked.feasible and allocator.last_path == "full"
    assert allocator.solve(weight_wrench(1.0), p, n, c).feasible
    assert allocator.solve(weight_wrench(1.01), p, n, c).feasible
    assert allocator.last_path == "fast"


def test_fast_path_can_be_switched_off() -> None:
    p, n, c = ring_grasp(3)
    allocator = PyramidAllocator(3, 0.5, 1.0, 1.0, settings=PyramidSettings(fast_path=False))
    assert allocator.solve(weight_wrench(1.0), p, n, c).feasible
    assert allocator.last_path == "full"
    assert allocator.path_counts == {"fast": 0, "full": 1}


def test_fast_path_takes_strided_read_only_and_list_inputs() -> None:
    rng = np.random.default_rng(11)
    problem = grasp_sequence(rng, 4, 1)[0]
    args = (problem.wrench_W, problem.contact_points_W, problem.normals_W, problem.com_W)
    reference = PyramidAllocator(4, problem.mu, 1.0, 0.5).solve(*args)
    assert reference.feasible

    frozen = [np.array(a) for a in args]
    for a in frozen:
        a.flags.writeable = False
    strided = [np.asfortranarray(problem.contact_points_W), np.asfortranarray(problem.normals_W)]
    variants = {
        "read-only": (*frozen, None),
        "column-major": (problem.wrench_W, *strided, problem.com_W, None),
        "lists": (*(a.tolist() for a in args), None),
        "inf limits": (*args, np.full(4, np.inf)),
        "scalar limit": (*args, 1e6 * float(np.linalg.norm(problem.wrench_W))),
    }
    for name, variant in variants.items():
        allocator = PyramidAllocator(4, problem.mu, 1.0, 0.5)
        result = allocator.solve(*variant)
        assert allocator.last_path == "fast", name
        np.testing.assert_allclose(result.forces_W, reference.forces_W, rtol=0.0, atol=1e-12, err_msg=name)
        assert result.objective == pytest.approx(reference.objective, rel=1e-12), name
