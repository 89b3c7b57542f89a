"""Estimators used by the agent: the contact-force estimate f̂_e and its rate."""

from qmhil.estimation.force import (
    ForceEstimate,
    ForceEstimator,
    KalmanForceEstimator,
    KalmanForceParams,
    KalmanForceState,
    LowPassForceEstimator,
    LowPassForceParams,
    LowPassForceState,
    constant_rate_model,
)

__all__ = [
    "ForceEstimate",
    "ForceEstimator",
    "KalmanForceEstimator",
    "KalmanForceParams",
    "KalmanForceState",
    "LowPassForceEstimator",
    "LowPassForceParams",
    "LowPassForceState",
    "constant_rate_model",
]
