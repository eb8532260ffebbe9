r"""The paper's real-time iterative limits (section 3.2.2), for comparison with the exact LP.

The paper: evaluate the fast WEC without torque constraints, compute the motor torques of
eq. 7 at the resulting limits, and reduce the limits until the torques hold. The paper does not
say by how much each step reduces the limit, nor which tension distribution it uses with more
than three live cables. Our reading, fixed here:

1. ``[A_0, B_0]``: the exact limits without torque rows (what the geometric fast WEC returns).
2. Candidates for the upper limit ``B_j = a_ref + (B_0 - a_ref) gamma^j``, ``j = 0..N-1``, with
   ``a_ref = (A_0 + B_0) / 2`` and the shrink factor ``gamma`` (and the mirror image for the
   lower limit). All candidates are checked at once (vectorised) and the first that passes is
   returned; none passing gives an infeasible sample.
3. Check at a candidate ``a``: the tensions are the unique solution with three live cables and
   the closed-form distribution ``tau = tau_mid + S^+ (m (a d - g) - S tau_mid)`` with more
   (``tau_mid = (tau_min + tau_max)/2``); they must lie within the tension bounds and give
   torques (eq. 7) within ``[c_min, c_max]``.

Every passing candidate is a feasible point of the exact LP, so the iterative interval is
always inside the exact one; how far inside is what the comparison shows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcable.limits.exact import limits_four, limits_three, limits_zonotope
from jaxcable.limits.problem import LineProblem, stacked

#: Defaults of the iterative method (our choice: the paper gives none).
DEFAULT_ITERATIONS = 40
DEFAULT_SHRINK = 0.9


def _tensions(p: LineProblem, a: jax.Array) -> jax.Array:
    """Tension distribution at acceleration ``a`` (``a``: ``(N,)`` -> ``(N, k)``)."""
    w = p.mass * (a[:, None] * p.d[None, :] - p.gravity[None, :])  # (N, 3) required S tau
    tau_mid = 0.5 * (p.tau_min + p.tau_max)
    s = p.u.T  # (3, k) live columns of S
    pinv = jnp.linalg.pinv(s)  # (k, 3); equals S^{-1} with three live cables
    return tau_mid[None, :] + (w - (s @ tau_mid)[None, :]) @ pinv.T


def _passes(p: LineProblem, a: jax.Array) -> jax.Array:
    tau = _tensions(p, a)
    rtol = 1e3 * float(jnp.finfo(tau.dtype).eps)
    tol = (rtol * (1.0 + p.tau_max))[None, :]
    lo, hi = p.tau_min[None, :], p.tau_max[None, :]
    ok = jnp.all((tau >= lo - tol) & (tau <= hi + tol), axis=-1)
    # Eq. 7 with r'' = a d: c = -rho tau - e a - kappa.
    c = -p.rho[None, :] * tau - p.e[None, :] * a[:, None] - p.kappa[None, :]
    ctol = (rtol * (1.0 + jnp.abs(p.c_max) + jnp.abs(p.c_min)))[None, :]
    lo, hi = p.c_min[None, :], p.c_max[None, :]
    ok = ok & jnp.all((c >= lo - ctol) & (c <= hi + ctol), axis=-1)
    return ok


def limits_iterative(
    p: LineProblem,
    iterations: int = DEFAULT_ITERATIONS,
    shrink: float = DEFAULT_SHRINK,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Iterative limits with actuator dynamics (see module docstring).

    Returns ``(a_min, a_max, feasible)``; NaN limits where infeasible.
    """
    k = len(p.u)
    solver = {3: limits_three, 4: limits_four}.get(k, limits_zonotope)
    a0_min, a0_max, ok0 = solver(p, actuator=False)
    p = stacked(p)
    a0_min = jnp.where(ok0, a0_min, 0.0)
    a0_max = jnp.where(ok0, a0_max, 0.0)
    ref = 0.5 * (a0_min + a0_max)
    factors = shrink ** jnp.arange(iterations, dtype=p.u.dtype)
    cand_max = ref + (a0_max - ref) * factors
    cand_min = ref + (a0_min - ref) * factors
    pass_max = _passes(p, cand_max)
    pass_min = _passes(p, cand_min)
    # First passing candidate (argmax of a boolean returns the first True).
    a_max = cand_max[jnp.argmax(pass_max)]
    a_min = cand_min[jnp.argmax(pass_min)]
    feasible = ok0 & jnp.any(pass_max) & jnp.any(pass_min)
    nan = jnp.asarray(jnp.nan, p.u.dtype)
    return jnp.where(feasible, a_min, nan), jnp.where(feasible, a_max, nan), feasible
