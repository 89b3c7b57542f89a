"""Fixtures for the allocation tests."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["osqp", "clarabel"])
def method(request: pytest.FixtureRequest) -> str:
    """Every allocation method, so contract tests run against each implementation."""
    return str(request.param)
