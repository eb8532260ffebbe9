r"""Design with gradients: objectives whose derivatives mean something, bounded tuning of the
safe poses and the actuator and strategy floats, and sensitivity (elasticities checked against
finite differences). Built on the batch rollout (:mod:`jaxcable.recovery`) and the failure
studies (:mod:`jaxcable.studies`), which verify a tuned design by unsmoothed rollouts.

* :mod:`~jaxcable.design.objectives`: the smooth recovery cost over a batch, the exact
  braking-margin objective of the limit kernels, the SP's static tension margin, a size cost.
* :mod:`~jaxcable.design.variables`: design variables (``sp.3.x``, ``robot.rho``, ...).
* :mod:`~jaxcable.design.optimize`: bounded L-BFGS-B (the only module importing jaxopt), with
  the optimiser's status.
* :mod:`~jaxcable.design.tune`: the tuning problem (held-out states disjoint from the training
  states), the verdict of designs by full rollouts and the paired held-out verdict.
* :mod:`~jaxcable.design.screen`: the screen, candidate designs judged by their training
  verdict before the gradient refinement.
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
from jaxcable.design.optimize import Iterate, Outcome, minimize_bounded
from jaxcable.design.screen import candidates, ranking, run_screen
from jaxcable.design.sensitivity import METRICS, Sensitivity, elasticities, parameters
from jaxcable.design.tune import (
    TuneSpec,
    Verdict,
    evaluate,
    evaluate_states,
    held_out_metrics,
    objective,
    paired_verdict,
    value_and_grad,
    verdict_metrics,
    verdicts,
)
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
    "Outcome",
    "minimize_bounded",
    "candidates",
    "ranking",
    "run_screen",
    "METRICS",
    "Sensitivity",
    "elasticities",
    "parameters",
    "TuneSpec",
    "Verdict",
    "evaluate",
    "evaluate_states",
    "held_out_metrics",
    "objective",
    "paired_verdict",
    "value_and_grad",
    "verdict_metrics",
    "verdicts",
    "DesignSpace",
    "Variable",
]
