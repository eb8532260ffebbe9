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
from jaxcable.model.vectors import (
    matvec,
    rany,
    reduce_last,
    rmax,
    rmin,
    solve3,
    vecmat,
    weighted_gram,
)

#: Defaults of the iterative method (our choice: the paper gives none).
DEFAULT_ITERATIONS = 40
DEFAULT_SHRINK = 0.9


def _affine(p: LineProblem) -> tuple[jax.Array, jax.Array]:
    r"""The tension distribution as an affine function of the acceleration,
    ``tau(a) = t0 + a t1`` (``(k,)`` each): ``tau = tau_mid + S^+ (m (a d - g) - S tau_mid)``,
    the minimum-norm correction with ``S^+ = S^T (S S^T)^-1`` (equal to ``S^-1`` with three live
    cables), by 3 x 3 solves by the adjugate (elementwise; an SVD-based pinv called LAPACK per
    sample, slow in batches and unsafe on several host devices)."""
    tau_mid = 0.5 * (p.tau_min + p.tau_max)
    u = p.u  # (k, 3): rows are the live columns of S
    gram = weighted_gram(jnp.ones_like(tau_mid), u)
    rhs = jnp.stack([-p.mass * p.gravity - vecmat(tau_mid, u), p.mass * p.d])  # (2, 3)
    corr = solve3(jnp.broadcast_to(gram, (2, 3, 3)), rhs)
    return tau_mid + matvec(u, corr[0]), matvec(u, corr[1])


def _tensions(p: LineProblem, a: jax.Array, aff=None) -> jax.Array:
    """Tension distribution at accelerations ``a`` (``a``: ``(N,)`` -> ``(N, k)``)."""
    t0, t1 = _affine(p) if aff is None else aff
    return t0[None, :] + a[:, None] * t1[None, :]


def _passes(p: LineProblem, a: jax.Array, aff=None) -> jax.Array:
    tau = _tensions(p, a, aff)
    rtol = 1e3 * float(jnp.finfo(tau.dtype).eps)
    tol = (rtol * (1.0 + p.tau_max))[None, :]
    lo, hi = p.tau_min[None, :], p.tau_max[None, :]
    ok = reduce_last(jnp.logical_and, (tau >= lo - tol) & (tau <= hi + tol))
    # Eq. 7 with r'' = a d: c = -rho tau - e a - kappa.
    c = -p.rho[None, :] * tau - p.e[None, :] * a[:, None] - p.kappa[None, :]
    ctol = (rtol * (1.0 + jnp.abs(p.c_max) + jnp.abs(p.c_min)))[None, :]
    lo, hi = p.c_min[None, :], p.c_max[None, :]
    ok = ok & reduce_last(jnp.logical_and, (c >= lo - ctol) & (c <= hi + ctol))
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
    return refine_iterative(p, solver(p, actuator=False), iterations, shrink)


def refine_iterative(
    p: LineProblem,
    start: tuple[jax.Array, jax.Array, jax.Array],
    iterations: int = DEFAULT_ITERATIONS,
    shrink: float = DEFAULT_SHRINK,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Steps 2-3 of the module docstring from ``start``, the exact limits without torque rows
    ``(A_0, B_0, feasible)`` of step 1 (:func:`limits_iterative` computes them; the planning
    variants as data share them with the exact method's kernel)."""
    a0_min, a0_max, ok0 = start
    p = stacked(p)
    a0_min = jnp.where(ok0, a0_min, 0.0)
    a0_max = jnp.where(ok0, a0_max, 0.0)
    ref = 0.5 * (a0_min + a0_max)
    aff = _affine(p)
    lower, upper = _passing_interval(p, aff)
    a_max, ok_max = _first_passing(p, aff, ref, a0_max, lower, upper, iterations, shrink)
    a_min, ok_min = _first_passing(p, aff, ref, a0_min, lower, upper, iterations, shrink)
    feasible = ok0 & ok_max & ok_min
    nan = jnp.asarray(jnp.nan, p.u.dtype)
    return jnp.where(feasible, a_min, nan), jnp.where(feasible, a_max, nan), feasible


def _passing_interval(p: LineProblem, aff) -> tuple[jax.Array, jax.Array]:
    r"""The accelerations ``[lower, upper]`` at which the distribution of :func:`_tensions`
    passes the check: its tensions and torques are affine in ``a``, so the passing set is an
    interval (bounds without the check's rounding tolerance; the candidates near them are
    checked by :func:`_passes` itself)."""
    t0, t1 = aff
    c0 = -p.rho * t0 - p.kappa  # eq. 7 with r'' = a d: c = -rho tau - e a - kappa
    c1 = -p.rho * t1 - p.e
    # Rows r0 + r1 a >= 0.
    r0 = jnp.concatenate([t0 - p.tau_min, p.tau_max - t0, c0 - p.c_min, p.c_max - c0])
    r1 = jnp.concatenate([t1, -t1, c1, -c1])
    safe = jnp.where(r1 == 0, 1.0, r1)
    root = -r0 / safe
    inf = jnp.asarray(jnp.inf, r0.dtype)
    lower = rmax(jnp.where(r1 > 0, root, -inf))
    upper = rmin(jnp.where(r1 < 0, root, inf))
    # A row with zero slope holds everywhere or nowhere.
    flat_bad = rany((r1 == 0) & (r0 < 0))
    return jnp.where(flat_bad, inf, lower), jnp.where(flat_bad, -inf, upper)


def _first_passing(p, aff, ref, a0, lower, upper, iterations, shrink):
    r"""The first passing candidate ``a_j = ref + (a0 - ref) shrink^j`` (``j < iterations``)
    and whether there is one, without checking all of them: the candidates move monotonically
    towards ``ref`` and the passing set is an interval, so the first one inside it follows in
    closed form; the three candidates around that index are checked with :func:`_passes`
    (rounding at the interval's ends decides which of them), which gives exactly the result
    of checking every candidate in turn (tested against that scan)."""
    span = a0 - ref
    bound = jnp.where(span > 0, upper, lower)  # the side of the interval the candidates enter
    ratio = (bound - ref) / jnp.where(span == 0, 1.0, span)
    # The first j with shrink^j <= ratio (0 if a0 is already inside; none if ratio <= 0).
    est = jnp.ceil(jnp.log(jnp.where(ratio > 0, jnp.minimum(ratio, 1.0), 1.0)) / jnp.log(shrink))
    est = jnp.where((span == 0) | (ratio >= 1), 0.0, jnp.where(ratio > 0, est, iterations))
    j = jnp.clip(est - 1 + jnp.arange(3, dtype=ref.dtype), 0, iterations - 1)
    cand = ref + span * shrink**j
    passes = _passes(p, cand, aff) & (est <= iterations)
    return cand[jnp.argmax(passes)], jnp.any(passes)
