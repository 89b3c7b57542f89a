"""``qmhil check``: refuse, before anything flies, a scenario the team cannot hold (DESIGN §6 "Before flight").

:func:`check_scenario` evaluates the thrust budget, the arm joint torques, the friction cones with the slip
margin along the whole sampled reference and the grasp-stability bound, from the model and the scenario only
(no simulation), and returns a :class:`CheckReport`: ``accepted``, else the ``binding`` limit and one
``sentence`` naming it and what would lift it, with ``rows`` (one per limit, per vehicle) for the table.
"""

from qmhil.check.core import ROTOR_RESERVE, THRUST_RESERVE, check_scenario
from qmhil.check.report import KINDS, CheckReport, CheckRow, VehicleValue
from qmhil.check.samples import DEFAULT_DT_S

__all__ = [
    "DEFAULT_DT_S",
    "KINDS",
    "ROTOR_RESERVE",
    "THRUST_RESERVE",
    "CheckReport",
    "CheckRow",
    "VehicleValue",
    "check_scenario",
]
