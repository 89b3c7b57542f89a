"""Every shipped config passes the physics limits; the provisional stability bound's verdict on each, pinned.

The stability bound (:func:`qmhil.control.derived.grasp_limits`) is provisional: k_t = m_L · position_gain
(26.1 N/m for these vehicles) and r = 0.1 m give f_n ≤ 2.01 N on the 0.1 m spheres. transport's allocation
floor (fn_min_N = 2.2 N) and paper_fig5's 0.6 kg after the added mass (friction needs 2.28 N) are above it,
and both fly with 0 slips in process: the xfails are the bound's, strict, so they fail loudly once the
control design moves the bound.
"""

from __future__ import annotations

import pytest
from check_helpers import CONFIGS, SHIPPED

from qmhil.check import check_scenario
from qmhil.config import load_scenario

_PROVISIONAL = {
    "transport": "provisional grasp_limits bound f_n ≤ 2.01 N < the config's allocation floor fn_min_N = 2.2 N",
    "paper_fig5": "provisional grasp_limits bound f_n ≤ 2.01 N < 2.28 N that friction needs for the 0.6 kg "
                  "(0.4 kg + the 0.2 kg fault) with μ_eff = 0.56",
}


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_passes_thrust_torque_friction_and_geometry(name: str) -> None:
    r = check_scenario(load_scenario(CONFIGS / f"{name}.toml"))
    failed = [(x.key, x.required, x.available) for x in r.rows if x.status == "fail" and x.kind != "stability"]
    assert failed == []
    assert r.samples >= 400  # the whole reference, every 25 ms


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(reason=_PROVISIONAL[n], strict=True)) if n in _PROVISIONAL else n
    for n in SHIPPED
])
def test_every_shipped_config_is_accepted(name: str) -> None:
    r = check_scenario(load_scenario(CONFIGS / f"{name}.toml"))
    assert r.accepted, r.sentence
    assert r.binding == "" and r.sentence == ""
