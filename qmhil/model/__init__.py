"""Rigid-body models of the quadrotor-manipulators (Pinocchio)."""

from qmhil.model.qm import (
    Decomposition,
    QMModel,
    build_qm_model,
    coriolis_matrix_E,
    decompose,
    ee_position,
    inertia_decomposed,
)

__all__ = [
    "Decomposition",
    "QMModel",
    "build_qm_model",
    "coriolis_matrix_E",
    "decompose",
    "ee_position",
    "inertia_decomposed",
]
