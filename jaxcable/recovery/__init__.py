r"""The recovery strategy after a cable failure (paper sections 3-4), end to end.

* :mod:`~jaxcable.recovery.types`: the failure, the settings, the phases and the results;
* :mod:`~jaxcable.recovery.connecting`: the connecting path (eq. 18 and section 3.1.2);
* :mod:`~jaxcable.recovery.planner`: the straight-line planner (eq. 23, the scenarios of
  Fig. 4);
* :mod:`~jaxcable.recovery.plant`: the coupled robot-and-actuator dynamics (eqs. 4-6, 15);
* :mod:`~jaxcable.recovery.rollout`: the closed-loop rollout (controller, sensing, summary);
* :mod:`~jaxcable.recovery.dataset`: a rollout as a labelled :class:`xarray.Dataset`.

Third layer (beside :mod:`jaxcable.maps`): imports :mod:`jaxcable.limits` and
:mod:`jaxcable.model`, never the maps.
"""

from jaxcable.recovery.planner import Mode, Scenario

# (The batch function ``rollout`` stays in its module: re-exported here, it would shadow the
# module ``jaxcable.recovery.rollout`` for ``import ... as``.)
from jaxcable.recovery.rollout import LineTrace, line_rollout, simulate, simulate_batch
from jaxcable.recovery.types import PHASES, FailureCase, Phase, Settings, Summary, Trajectory

__all__ = [
    "FailureCase",
    "LineTrace",
    "Mode",
    "PHASES",
    "Phase",
    "Scenario",
    "Settings",
    "Summary",
    "Trajectory",
    "line_rollout",
    "simulate",
    "simulate_batch",
]
