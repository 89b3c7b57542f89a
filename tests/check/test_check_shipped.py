"""Every shipped config passes every limit of the check, the grasp-stability bound included
(:func:`qmhil.control.derived.grasp_limits`)."""

from __future__ import annotations

import pytest
from check_helpers import CONFIGS, SHIPPED

from qmhil.check import check_scenario
from qmhil.config import load_scenario


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_passes_thrust_torque_friction_and_geometry(name: str) -> None:
    r = check_scenario(load_scenario(CONFIGS / f"{name}.toml"))
    failed = [(x.key, x.required, x.available) for x in r.rows if x.status == "fail" and x.kind != "stability"]
    assert failed == []
    assert r.samples >= 400  # the whole reference, every 25 ms


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_is_accepted(name: str) -> None:
    r = check_scenario(load_scenario(CONFIGS / f"{name}.toml"))
    assert r.accepted, r.sentence
    assert r.binding == "" and r.sentence == ""
