r"""Design with gradients: objectives whose derivatives mean something, bounded tuning of the
safe poses and the actuator and strategy floats, and sensitivity (elasticities checked against
finite differences). Built on the batch rollout (:mod:`jaxcable.recovery`) and the failure
studies (:mod:`jaxcable.studies`), which verify a tuned design by unsmoothed rollouts.

* :mod:`~jaxcable.design.objectives`: the smooth recovery cost over a batch, the exact
  braking-margin objective of the limit kernels, the SP's static tension margin, a size cost.
* :mod:`~jaxcable.design.variables`: design variables (``sp.3.x``, ``robot.rho``, ...).
* :mod:`~jaxcable.design.optimize`: bounded L-BFGS-B (the only module importing jaxopt).
* :mod:`~jaxcable.design.tune`: the tuning problem and its held-out verdict.
* :mod:`~jaxcable.design.sensitivity`: elasticities by forward mode and by finite differences.
"""

from jaxcable.design.objectives import (
    CostWeights,
    aggregate,
    braking_margin,
    cvar,
    recovery_objective,
    size_cost,
    sp_tension_margin,
    state_costs,
)
from jaxcable.design.optimize import Iterate, minimize_bounded
from jaxcable.design.sensitivity import METRICS, Sensitivity, elasticities, parameters
from jaxcable.design.tune import TuneSpec, evaluate, held_out_metrics, objective, value_and_grad
from jaxcable.design.variables import DesignSpace, Variable

__all__ = [
    "CostWeights",
    "aggregate",
    "braking_margin",
    "cvar",
    "recovery_objective",
    "size_cost",
    "sp_tension_margin",
    "state_costs",
    "Iterate",
    "minimize_bounded",
    "METRICS",
    "Sensitivity",
    "elasticities",
    "parameters",
    "TuneSpec",
    "evaluate",
    "held_out_metrics",
    "objective",
    "value_and_grad",
    "DesignSpace",
    "Variable",
]
