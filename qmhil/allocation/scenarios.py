"""Random grasp problems for the allocation tests and benchmark.

Geometry is an object in the world frame (NED) with contacts on its surface and inward normals: a sphere,
a box or a ring of vehicles around a cylinder. Wrenches are gravity-like loads (hold a mass against
``g_W = [0, 0, +9.81]`` while accelerating) or arbitrary directions. Every draw comes from the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

__all__ = ["GRAVITY_W", "GraspProblem", "grasp_sequence", "random_grasp"]

FloatArray = NDArray[np.float64]

GRAVITY_W = np.array([0.0, 0.0, 9.81])
"""Gravity in the world frame (NED, down is +z), m/s²."""


@dataclass(frozen=True)
class GraspProblem:
    """One distribution problem: the arguments of ``distribute`` / ``Allocator.solve`` plus μ."""

    wrench_W: FloatArray  # (6,) [F; T] the contacts must apply to the object, N and N·m
    contact_points_W: FloatArray  # (N, 3) m
    normals_W: FloatArray  # (N, 3) inward unit normals
    com_W: FloatArray  # (3,) m
    mu: float  # friction coefficient
    fn_max: FloatArray | None  # (N,) per-contact normal-force limit, N, or None

    @property
    def n_contacts(self) -> int:
        return int(self.contact_points_W.shape[0])


def random_grasp(
    rng: np.random.Generator,
    n_contacts: int,
    mu_range: tuple[float, float] = (0.2, 1.2),
    fn_max_probability: float = 0.0,
    kind: str | None = None,
) -> GraspProblem:
    """A random grasp of ``n_contacts`` contacts on a random object with a random load.

    ``kind`` is ``"sphere"`` (contacts anywhere on a sphere: some grasps cannot hold every load),
    ``"box"``, ``"ring"`` (vehicles around a cylinder, the cooperative-transport layout) or None for a
    random one of the three. With probability ``fn_max_probability`` each contact gets a normal-force
    limit between 0.3 and 3 times the even share of the applied force.
    """
    if kind is None:
        kind = ("sphere", "box", "ring")[int(rng.integers(3))]
    if kind == "sphere":
        points, normals, size = _sphere_contacts(rng, n_contacts)
    elif kind == "box":
        points, normals, size = _box_contacts(rng, n_contacts)
    elif kind == "ring":
        points, normals, size = _ring_contacts(rng, n_contacts)
    else:
        raise ValueError(f"unknown grasp kind {kind!r}")
    com = rng.normal(scale=0.15 * size, size=3)
    wrench = _random_wrench(rng, size)
    fn_max = None
    if rng.random() < fn_max_probability:
        share = np.linalg.norm(wrench[0:3]) / n_contacts
        fn_max = share * rng.uniform(0.3, 3.0, size=n_contacts)
    mu = float(rng.uniform(*mu_range))
    return GraspProblem(wrench, points, normals, com, mu, fn_max)


def grasp_sequence(
    rng: np.random.Generator,
    n_contacts: int,
    n_steps: int,
    rotation_step: float = 0.01,
    wrench_step: float = 0.01,
    kind: str | None = "ring",
) -> list[GraspProblem]:
    """A slowly varying sequence, like successive control ticks: the grasp rotates about the CoM by a
    random ``rotation_step`` rad per step and the wrench takes a random-walk step of ``wrench_step``
    times its size. ``kind`` as in :func:`random_grasp`."""
    base = random_grasp(rng, n_contacts, kind=kind)
    problems = [base]
    scale = float(np.linalg.norm(base.wrench_W[0:3]))
    size = float(np.max(np.linalg.norm(base.contact_points_W - base.com_W, axis=1)))
    current = base
    for _ in range(n_steps - 1):
        R = _rotation(rng.normal(scale=rotation_step, size=3))
        points = (current.contact_points_W - current.com_W) @ R.T + current.com_W
        normals = current.normals_W @ R.T
        step = rng.normal(size=6) * wrench_step * scale
        step[3:6] *= 0.2 * size
        current = replace(current, contact_points_W=points, normals_W=normals, wrench_W=current.wrench_W + step)
        problems.append(current)
    return problems


# --- private helpers -------------------------------------------------------------------------------


def _unit(v: FloatArray) -> FloatArray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _sphere_contacts(rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray, float]:
    radius = float(rng.uniform(0.2, 1.0))
    directions = _unit(rng.normal(size=(n, 3)))
    return radius * directions, -directions, radius


def _box_contacts(rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray, float]:
    half = rng.uniform(0.1, 0.6, size=3)
    # Faces in opposite pairs first so that most boxes are squeezed from both sides.
    faces = np.concatenate([rng.permutation(6) for _ in range((n + 5) // 6)])[:n]
    points = rng.uniform(-half, half, size=(n, 3))
    normals = np.zeros((n, 3))
    for i, face in enumerate(faces):
        axis, sign = divmod(int(face), 2)
        outward = 1.0 if sign == 0 else -1.0
        points[i, axis] = outward * half[axis]
        normals[i, axis] = -outward
    return points, normals, float(np.linalg.norm(half))


def _ring_contacts(rng: np.random.Generator, n: int) -> tuple[FloatArray, FloatArray, float]:
    radius = float(rng.uniform(0.2, 1.0))
    angles = 2.0 * np.pi * np.arange(n) / n + rng.normal(scale=0.3 / n, size=n)
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros(n)], axis=1)
    heights = rng.uniform(-0.2, 0.2, size=n) * radius
    points = radius * radial + heights[:, None] * np.array([0.0, 0.0, 1.0])
    tilt = rng.normal(scale=0.2, size=n)
    normals = _unit(-radial + tilt[:, None] * np.array([0.0, 0.0, 1.0]))
    return points, normals, radius


def _random_wrench(rng: np.random.Generator, size: float) -> FloatArray:
    if rng.random() < 0.7:
        mass = float(rng.uniform(0.5, 10.0))
        accel = rng.normal(scale=2.0, size=3)
        force = mass * (accel - GRAVITY_W)
        torque = rng.normal(scale=0.1 * mass * 9.81 * size, size=3)
    else:
        force = rng.normal(scale=30.0, size=3)
        torque = rng.normal(scale=3.0 * size, size=3)
    return np.concatenate([force, torque])


def _rotation(rotvec: FloatArray) -> FloatArray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-15:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)
