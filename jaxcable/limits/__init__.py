r"""Acceleration limits (paper eqs. 17, 20-22) and the residual workspace (section 3).

* :mod:`~jaxcable.limits.problem`: the LP of one sample reduced to per-cable rows;
* :mod:`~jaxcable.limits.exact`: the exact solvers (3, 4 and any number of live cables);
* :mod:`~jaxcable.limits.iterative`: the paper's real-time iterative method (section 3.2.2);
* :mod:`~jaxcable.limits.api`: :func:`limits_kernel` (one sample) and :func:`accel_limits`
  (any batch, jitted);
* :mod:`~jaxcable.limits.workspace`: static equilibrium, the residual workspace's slices and
  the paper's safe pose (their barycentre).

Second layer: imports :mod:`jaxcable.model` only.
"""

from jaxcable.limits.api import METHODS, Limits, LineProblem, accel_limits, limits_kernel
from jaxcable.limits.workspace import slice_barycentre, slice_mask, static_equilibrium

__all__ = [
    "Limits",
    "LineProblem",
    "METHODS",
    "accel_limits",
    "limits_kernel",
    "slice_barycentre",
    "slice_mask",
    "static_equilibrium",
]
