r"""Tension distribution and the connecting-path LP for any number of live cables (issue 17, A).

The 4-cable recovery (``rollout._distribute``, :func:`jaxcable.recovery.connecting.connect_lp`)
relies on exactly three live cables, where ``S tau = w`` pins the tensions. With ``k > 3`` live
cables (a 5- to 8-cable robot with one or two broken) the tensions that give a force form a
``(k - 3)``-dimensional polytope and both problems become optimisation problems. The kernels
here take one sample and a 0/1 mask of the live (or broken) cables, which may be traced, for
any ``m``; the caller jits and vmaps them. Nothing is wired into the rollout yet.

**Tension distribution** (:func:`distribute_exact`). For the force ``w = m (a - g)`` [N]:

.. math::
    \min_\tau\ \tfrac12 \|\tau - \tau_{mid}\|^2 \quad\text{s.t.}\quad S\tau = w,\quad
    \tau_{\min} \le \tau_l \le \tau_{\max}\ (\text{live } l),\quad \tau_l = 0\ (\text{dead } l),

``S`` with the unit vectors ``u_l`` as columns (eq. 1), ``tau_mid`` the middle of the bounds. A
dead cable gets the box ``[0, 0]`` and needs no special case. Dualising the equality only, the
minimiser over the box for a multiplier ``lam`` (3,) is ``tau(lam) = clip(tau_mid + S^T lam, lo,
hi)``; the dual is concave, piecewise quadratic, with gradient ``w - S tau(lam)``. KKT is then
the 3-equation system ``F(lam) = S tau(lam) - w = 0`` (stationarity and complementarity hold by
construction of the clip, so ``||S tau - w||`` is the whole KKT residual). Solved by a
semismooth Newton method in ``lam``: generalized Jacobian ``J = S D S^T`` (``D`` the free
cables) plus ``mu I`` (``mu = NEWTON_MU_EPS`` eps per live cable: ``J`` is singular while the
free cables do not span R^3), with an **exact line search** on the dual (its directional
derivative is continuous, non-increasing and piecewise linear with at most ``2m`` breakpoints:
evaluated at all of them, the root interpolated on the bracketing piece). Start: the
minimum-norm solution ``lam_0 = (S S^T)^{-1} (w - S tau_mid)`` of ``_distribute``, so with three
live cables in bounds the answer is that 3x3 solve. Once the active set is right a Newton step
is exact. The loop is a ``lax.while_loop`` capped at ``NEWTON_ITERS`` that stops at a residual of
``STOP_RTOL_EPS`` eps of the scale (``scale = ||w|| + sum_l hi_l`` [N]) and does not run for
infeasible samples; under ``vmap`` a batch runs as long as its slowest sample. ``ok``: feasible
and ``||S tau - w|| <= CERT_RTOL_EPS`` eps of the scale.

Feasibility (an admissible distribution exists, ``feasible``) is decided apart from the
iteration, exactly: ``w`` must lie in the zonotope ``S [lo, hi]``, the intersection of its slabs
normal to ``u_i x u_j`` (as :func:`jaxcable.limits.exact.limits_zonotope`; dead cables are
zero-width generators), to ``FEAS_RTOL_EPS`` eps of the scale; the live cables must span R^3
(``det(S S^T)`` above ``SPAN_TOL_EPS`` eps) and the end effector must not sit on a live anchor.

**Infeasible fallback** (``fallback=True``): the box-constrained least-squares force fit,
``min ||S tau - w||`` over the box, with ``shortfall = ||S tau - w||`` [N]. For ``w`` outside the
zonotope the closest point lies on a facet; in general position the facets are the
parallelograms spanned by ``u_i``, ``u_j`` (the other cables at the bound the facet normal
picks), so the fit is the best of a 2-variable box QP per facet and side (the interior
stationary point and the four edges), in closed form, and its minimiser is unique (no
"closest to the middle" tie is left). With three or more coplanar live cables (measure zero) a
facet is not a parallelogram, and the fallback is a point of the zonotope whose shortfall may
exceed the least-squares one. The clipped Newton iterate is one more candidate, so the fit is
never worse than it. ``fallback=False``: the clipped minimum-norm distribution (what
``_distribute`` commands) for callers that refit the infeasible samples in a masked pass.

Gradients: the loop runs on stopped gradients; ``lam`` carries the implicit derivative
``dlam = J^{-1} dF`` through one Newton step whose value is cancelled
(``x + (N(x) - stop_gradient(N(x)))``), so ``jax.grad`` is the derivative of the exact solution,
defined away from active-set changes (kinks). The fallback is differentiated through the closed
form of the winning facet.

**Connecting-path LP** (:func:`connect_lp_general`): the LP of :func:`connect_lp` (eq. 18, our
reading, ``shared/PAPER-NOTES.md``) over the tensions: maximise ``-f'_y - TIE f'_x`` with
``f = S tau + m g``, subject to ``f'_z = 0``, ``f'_x >= 0``, the tension box (broken cables at
0) and, with ``actuator``, the torque rows of eq. 17 at the current ``r``, ``v``
(``c_l = -(k_l/m) u_l . f - kappa_l - rho_l tau_l`` within the bounds at the motors' speeds).

Method, and why not :mod:`jaxcable.limits`. The feasible forces form a convex polygon ``P`` in
the ``(f'_x, f'_y)`` plane, and the limit kernels solve any number of cables exactly, but what
they return is ``P``'s *radial* function (the largest ``a`` with ``m a d`` in ``P``, on a ray
through the origin of the force plane), not its support function: maximising a linear objective
over ``P`` from radial queries is a search over the angle, finite only by walking ``P``'s edges,
whose lines the kernels do not return. Eliminating the tensions in two parameters instead (the
limits' zonotope rows) gives rows that are affine only on the cells of an arrangement of ``2k``
kink lines: ``O(k^2)`` cells times ``k (k-1)`` slabs, thousands of half-planes for ``k = 7``
before any vertex enumeration. So the LP is solved in tension space by a **dense bounded dual
simplex**: rows ``A tau`` (``f'_z``, ``f'_x`` and one torque row per cable, divided by ``rho_l``
to newtons) with slacks ``s = A tau`` boxed by the row bounds. Every variable is boxed
(``f'_x`` gets the redundant upper bound ``sum hi + m |g| + 1``; a broken cable's torque row is
``0 in [-1, 1]``), so the slack basis with each tension at the bound its cost sign picks is dual
feasible: no phase 1. Each pivot moves the most violated basic variable to its bound (dual
ratio test, ties to the largest pivot); "no eligible column" certifies infeasibility. The
tableau is ``(m + 2) x (2m + 2)`` (10 x 18 for ``m = 8``); a ``while_loop`` of at most
``SIMPLEX_ITERS_PER_ROW * (m + 2)`` pivots. The final basic solution is refined against the
original rows (one step of iterative refinement with the tableau's inverse, which also carries
the derivative ``dx_B = -B^{-1} (dB x_B + dN x_N)``, exact away from basis changes), and primal
and dual feasibility of that basis are checked to ``LP_RTOL_EPS`` eps (``ok``). The simplex
returns a vertex: with more than three live cables the optimal force is unique (the tie-break
makes the objective no edge normal), the tensions that give it need not be, and a vertex of
that face is returned.

Infeasible (no tensions meet the constraints, or a degenerate pose): ``ok=False``, force and
tensions zero, as :func:`connect_lp`.

Units: N, m, s. Dtype: that of ``r`` and the robot (float64 or float32); the tolerances are
multiples of the dtype's epsilon ``eps``.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.errors import InputError
from jaxcable.model.robot import CableRobot, motor_speed, speed_torque_bounds
from jaxcable.model.vectors import cross3, matvec, mdot, safe_sqrt, solve3, vecmat, weighted_gram
from jaxcable.recovery.connecting import TIE, Connect, moving_frame

__all__ = [
    "Distribution",
    "distribute_exact",
    "connect_lp_general",
    "NEWTON_ITERS",
    "SIMPLEX_ITERS_PER_ROW",
]

#: Cap on the Newton iterations of :func:`distribute_exact`. On 4,000 random states of the 6-
#: and 8-cable test layouts with 1-2 cables broken, 6 iterations gave every feasible sample to
#: 1e-13 N (4 left one uncertified); 10 leaves a margin, and ``ok`` flags a sample that needed
#: more.
NEWTON_ITERS = 10
#: Cap on the dual simplex pivots, per tableau row (``SIMPLEX_ITERS_PER_ROW * (m + 2)``). On the
#: same 4,000 states 2 per row solved every LP (1 per row left 0.2 % unfinished); 3 leaves a
#: margin, and ``ok`` is False for an LP that did not finish.
SIMPLEX_ITERS_PER_ROW = 3

# Tolerances, in multiples of the dtype's epsilon.
#: Zonotope slabs: the rounding of the O(m)-term support sums (the limits' FEAS_RTOL), of the
#: scale ``||w|| + sum hi``.
FEAS_RTOL_EPS = 256
#: Newton stops at this residual, of the scale (~the rounding of ``S tau`` with 8 terms).
STOP_RTOL_EPS = 16
#: ``ok``: residual ``||S tau - w||`` of the scale. Converged float64 residuals are ~10 eps,
#: float32 ones up to ~3e-4 relative where three free cables are nearly coplanar (measured);
#: it also leaves room for a ``w`` outside the zonotope by ``FEAS_RTOL_EPS``, called feasible.
CERT_RTOL_EPS = 1e4
#: Levenberg term of the Newton matrix, per live cable (its eigenvalues are O(1): unit
#: vectors). 1e3 stalled float32 where three free cables were nearly coplanar (lambda_min 4e-6).
NEWTON_MU_EPS = 10
#: ``det(S S^T)`` of the live unit vectors below this: they do not span R^3 (the limits use
#: 1e3 eps on ``det S``).
SPAN_TOL_EPS = 1e3
#: Primal and dual feasibility of the simplex's final basis, of the force scale
#: ``max tau_max + m |g|`` (and of ``1 + max |cost|`` for reduced costs).
LP_RTOL_EPS = 1e3


def _eps(dtype) -> float:
    return float(jnp.finfo(dtype).eps)


def _feas_rtol(dtype) -> float:
    return FEAS_RTOL_EPS * _eps(dtype)


def _cert_rtol(dtype) -> float:
    return CERT_RTOL_EPS * _eps(dtype)


def _newton_mu(dtype) -> float:
    return NEWTON_MU_EPS * _eps(dtype)


def _span_tol(dtype) -> float:
    return SPAN_TOL_EPS * _eps(dtype)


def _pivot_tol(dtype) -> float:
    # Smallest pivot the simplex accepts (the rows have O(1) coefficients): sqrt(eps).
    return float(np.sqrt(_eps(dtype)))


def _lp_rtol(dtype) -> float:
    return LP_RTOL_EPS * _eps(dtype)


class Distribution(NamedTuple):
    r"""A tension distribution for one sample (:func:`distribute_exact`).

    ``tau`` (m,) tensions [N] (zero on dead cables; within the bounds always), ``shortfall`` ()
    ``||S tau - w||`` [N] (rounding level where ``ok``; the fallback's misfit where
    infeasible), ``feasible`` () whether an admissible distribution exists, ``ok`` () feasible
    and certified (the residual below ``CERT_RTOL_EPS`` eps of the scale), ``lam`` (3,) the
    multiplier of ``S tau = w`` [N] (``tau = clip(tau_mid + S^T lam)``; zero where
    infeasible)."""

    tau: jax.Array
    shortfall: jax.Array
    feasible: jax.Array
    ok: jax.Array
    lam: jax.Array


def _mask(x, m: int, name: str) -> jax.Array:
    x = jnp.asarray(x)
    if x.shape != (m,):
        raise InputError(f"{name}: expected a mask of shape ({m},), got {x.shape}", field=name)
    return x != 0


def _check_live(live, m: int, field: str) -> None:
    if isinstance(live, jax.core.Tracer):
        return
    k = int(np.sum(np.asarray(live)))
    if k < 3:
        raise InputError(
            f"{field}: {m} cables with {m - k} broken leave {k} live; at least 3 are needed",
            field=field,
        )


def _unit_rows(anchors, r):
    """``u (m, 3)`` towards the anchors, lengths ``(m,)``, and whether ``r`` sits on one."""
    vec = anchors - r[None, :]
    length = safe_sqrt(mdot(vec, vec))
    tiny = jnp.finfo(r.dtype).tiny ** 0.5
    on = length <= tiny
    safe = jnp.where(on, 1.0, length)
    return vec / safe[:, None], safe, on


def _det3(g):
    return (
        g[0, 0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[2, 1])
        - g[0, 1] * (g[1, 0] * g[2, 2] - g[1, 2] * g[2, 0])
        + g[0, 2] * (g[1, 0] * g[2, 1] - g[1, 1] * g[2, 0])
    )


def _pairs(m: int):
    i, j = zip(*itertools.combinations(range(m), 2), strict=True)
    return np.array(i), np.array(j)


def _in_zonotope(u, lo, hi, w, scale):
    r"""Whether ``w`` lies in ``S [lo, hi]`` (slabs normal to ``u_i x u_j``; module docstring)."""
    i, j = _pairs(u.shape[0])
    n = cross3(u[i], u[j])  # (P, 3)
    nn = safe_sqrt(mdot(n, n))
    good = nn > 1e3 * _eps(u.dtype)
    n = n / jnp.where(good, nn, 1.0)[:, None]
    sig = mdot(n[:, None, :], u[None, :, :])  # (P, m)
    a, b = sig * lo[None, :], sig * hi[None, :]
    upper = jnp.sum(jnp.maximum(a, b), axis=1)
    lower = jnp.sum(jnp.minimum(a, b), axis=1)
    nw = mdot(n, w[None, :])
    tol = _feas_rtol(u.dtype) * scale
    holds = (nw <= upper + tol) & (nw >= lower - tol)
    return jnp.all(holds | ~good)


def _line_search(u, lo, hi, z0, p, w):
    r"""Exact maximiser ``t >= 0`` of the dual along ``lam + t p`` (module docstring): the root
    of ``phi'(t) = p . (w - S clip(z0 + t S^T p))``, continuous, non-increasing, piecewise linear.
    """
    s = matvec(u, p)  # (m,) S^T p
    pw = mdot(p, w)

    def dphi(t):  # t (K,)
        tau = jnp.clip(z0[None, :] + t[:, None] * s[None, :], lo[None, :], hi[None, :])
        return pw - mdot(tau, s[None, :])

    nz = s != 0
    s_safe = jnp.where(nz, s, 1.0)
    tb = jnp.concatenate([(lo - z0) / s_safe, (hi - z0) / s_safe])
    ok_b = jnp.concatenate([nz, nz]) & (tb > 0)
    inf = jnp.asarray(jnp.inf, u.dtype)
    tc = jnp.concatenate([jnp.zeros((1,), u.dtype), jnp.where(ok_b, tb, inf)])
    fin = jnp.isfinite(tc)
    dp = dphi(jnp.where(fin, tc, 0.0))
    pos = fin & (dp > 0)
    any_pos = jnp.any(pos)
    t_a = jnp.where(any_pos, jnp.max(jnp.where(pos, tc, -inf)), 0.0)
    phi_a = jnp.max(jnp.where(pos & (tc == t_a), dp, -inf))
    later = fin & (tc > t_a)
    t_n = jnp.min(jnp.where(later, tc, inf))
    phi_n = jnp.min(jnp.where(later & (tc == t_n), dp, inf))
    bounded = jnp.isfinite(t_n)
    denom = jnp.where(bounded, phi_a - phi_n, 1.0)
    denom = jnp.where(denom > 0, denom, 1.0)
    t_root = t_a + (jnp.where(bounded, t_n, 0.0) - t_a) * phi_a / denom
    # Unbounded (no breakpoint where phi' <= 0): the dual grows without end, w is outside the
    # zonotope; any step will do (the fallback answers those samples).
    t = jnp.where(bounded, jnp.clip(t_root, t_a, t_n), t_a + 1.0)
    return jnp.where(any_pos, t, 0.0)


def _newton(u, lo, hi, mid, w, alive, active, tol, iters):
    r"""The multiplier ``lam`` (3,) by semismooth Newton with exact line search (no gradient).

    A ``while_loop`` that takes at least one step (it also polishes the regularised start) and
    stops once ``||w - S tau|| <= tol`` or after ``iters`` steps; it does not start where
    ``active`` is False (the infeasible samples). Under ``vmap`` the batch runs until its
    slowest sample has converged, not always ``iters`` steps."""
    dtype = u.dtype
    mu = _newton_mu(dtype) * jnp.maximum(jnp.sum(alive), 1.0)
    reg = mu * jnp.eye(3, dtype=dtype)

    def residual(lam):
        z = mid + matvec(u, lam)
        g = w - vecmat(jnp.clip(z, lo, hi), u)
        return z, g, mdot(g, g) > tol * tol

    def body(carry):
        it, lam, z, g, _ = carry
        free = ((z > lo) & (z < hi)).astype(dtype)
        p = solve3(weighted_gram(free, u) + reg, g)
        lam = lam + _line_search(u, lo, hi, z, p, w) * p
        z, g, far = residual(lam)
        return it + 1, lam, z, g, far & (it + 1 < iters)

    lam0 = solve3(weighted_gram(alive, u) + reg, w - vecmat(mid, u))
    z0, g0, _ = residual(lam0)
    init = (jnp.zeros((), jnp.int32), lam0, z0, g0, active & (iters > 0))
    _, lam, *_ = jax.lax.while_loop(lambda c: c[-1], body, init)
    return lam, reg


def _facet_params(aa, bb, ab, ae, be, dtype):
    r"""The five candidates ``(s, t)`` in ``[0, 1]^2`` of ``min |e - s a - t b|^2`` on one facet,
    stacked on a new first axis: the interior stationary point (``valid`` False where it is not
    inside), then the edges ``s = 0``, ``s = 1``, ``t = 0``, ``t = 1``."""
    det = aa * bb - ab * ab
    inner = det > 1e3 * _eps(dtype) * aa * bb
    det_s = jnp.where(inner, det, 1.0)
    s_in = (bb * ae - ab * be) / det_s
    t_in = (aa * be - ab * ae) / det_s
    inner = inner & (s_in >= 0) & (s_in <= 1) & (t_in >= 0) & (t_in <= 1)
    aa_s, bb_s = jnp.where(aa > 0, aa, 1.0), jnp.where(bb > 0, bb, 1.0)

    def clip01(x, den_ok):
        return jnp.where(den_ok, jnp.clip(x, 0.0, 1.0), 0.0)

    zero, one = jnp.zeros_like(ae), jnp.ones_like(ae)
    s_c = [jnp.where(inner, s_in, 0.0), zero, one]
    s_c += [clip01(ae / aa_s, aa > 0), clip01((ae - ab) / aa_s, aa > 0)]
    t_c = [jnp.where(inner, t_in, 0.0), clip01(be / bb_s, bb > 0)]
    t_c += [clip01((be - ab) / bb_s, bb > 0), zero, one]
    return jnp.stack(s_c), jnp.stack(t_c), jnp.stack([inner] + [one > 0] * 4)


def _facet_fit(u, lo, hi, w, tau_extra):
    r"""Box-constrained least-squares fit ``min ||S tau - w||`` by the zonotope's facets (module
    docstring); ``tau_extra`` (m,) is one more candidate. Returns ``tau`` (m,).

    The winner is picked on stopped gradients over all facets; only its closed form is
    differentiated (a small graph: differentiating every candidate tripled the compile time)."""
    m = u.shape[0]
    dtype = u.dtype
    i, j = _pairs(m)
    sg = jax.lax.stop_gradient
    us, los, his, ws = sg(u), sg(lo), sg(hi), sg(w)
    sig = mdot(cross3(us[i], us[j])[:, None, :], us[None, :, :])  # (P, m): normal . u_l
    wid = his - los
    pair = jnp.asarray(np.eye(m)[i] + np.eye(m)[j], bool)  # (P, m)
    side = jnp.asarray([1.0, -1.0], dtype)[:, None, None]
    # Facet corners (both sides of every pair): the other cables at the bound the normal picks,
    # cables i and j at their lower bounds; the facet is corner + s a + t b, s, t in [0, 1].
    at_hi = (side * sig[None] > 0) & ~pair[None]  # (2, P, m)
    base = jnp.where(at_hi, his[None, None, :], los[None, None, :])
    e = ws[None, None, :] - vecmat(base, us[None, None])  # (2, P, 3): w - corner
    a = wid[i][:, None] * us[i]  # (P, 3)
    b = wid[j][:, None] * us[j]
    aa, bb, ab = (x[None] for x in (mdot(a, a), mdot(b, b), mdot(a, b)))  # (1, P)
    ae, be, ee = mdot(a[None], e), mdot(b[None], e), mdot(e, e)  # (2, P)
    s_c, t_c, valid = _facet_params(aa, bb, ab, ae, be, dtype)  # (5, 2, P)
    ae, be, ee, aa, bb, ab = (x[None] for x in (ae, be, ee, aa, bb, ab))
    # |e - s a - t b|^2 expanded (only used to pick the winner; the shortfall is recomputed).
    dist = ee - 2 * s_c * ae - 2 * t_c * be + s_c**2 * aa + 2 * s_c * t_c * ab + t_c**2 * bb
    dist = jnp.where(valid, dist, jnp.inf).reshape(-1)
    res = ws - vecmat(sg(tau_extra), us)
    dist = jnp.concatenate([dist, mdot(res, res)[None]])
    best = jnp.argmin(dist)
    c, sd, p = jnp.unravel_index(jnp.minimum(best, dist.shape[0] - 2), s_c.shape)

    # The winner again, differentiably.
    iw, jw = jnp.asarray(i)[p], jnp.asarray(j)[p]
    onehot_i = (jnp.arange(m) == iw).astype(dtype)
    onehot_j = (jnp.arange(m) == jw).astype(dtype)
    corner = jnp.where(at_hi[sd, p], hi, lo)
    width = hi - lo
    e1 = w - vecmat(corner, u)
    a1, b1 = width[iw] * u[iw], width[jw] * u[jw]
    s1, t1, _ = _facet_params(
        mdot(a1, a1), mdot(b1, b1), mdot(a1, b1), mdot(a1, e1), mdot(b1, e1), dtype
    )
    tau = corner + onehot_i * (s1[c] * width[iw]) + onehot_j * (t1[c] * width[jw])
    return jnp.where(best == dist.shape[0] - 1, tau_extra, tau)


def _prepare(robot, r, a, alive):
    m = robot.n_cables
    live = _mask(alive, m, "alive")
    _check_live(live, m, "alive")
    r, a = jnp.asarray(r), jnp.asarray(a)
    dtype = jnp.result_type(r.dtype, a.dtype, robot.anchors.dtype)
    r, a = r.astype(dtype), a.astype(dtype)
    alive_f = live.astype(dtype)
    u, _, on = _unit_rows(robot.anchors, r)
    lo, hi = robot.tau_min * alive_f, robot.tau_max * alive_f
    w = robot.mass * (a - robot.gravity)
    scale = safe_sqrt(mdot(w, w)) + jnp.sum(hi)
    spans = _det3(weighted_gram(alive_f, u)) > _span_tol(dtype)
    valid = spans & ~jnp.any(live & on)
    return u, lo, hi, w, scale, alive_f, valid


def _finish(tau, w, u, feasible, scale, lam):
    res = w - vecmat(tau, u)
    shortfall = safe_sqrt(mdot(res, res))
    ok = feasible & (shortfall <= _cert_rtol(tau.dtype) * scale)
    return Distribution(tau, shortfall, feasible, ok, jnp.where(feasible, lam, 0.0))


def distribute_exact(robot: CableRobot, r, a, alive, *, fallback: bool = True) -> Distribution:
    r"""Tensions for the force ``m (a - g)`` closest to the middle of the bounds, exactly, for any
    number (>= 3) of live cables (module docstring for the method and tolerances).

    Args:
        robot: the robot (``m`` cables; leaves may be traced).
        r: ``(3,)`` end-effector position [m].
        a: ``(3,)`` commanded acceleration [m/s^2].
        alive: ``(m,)`` 0/1 mask of the live cables (float or bool; may be traced; a concrete
            mask with fewer than 3 live cables raises :class:`~jaxcable.errors.InputError`).
        fallback: (static) where infeasible, return the box least-squares fit (module
            docstring; under ``vmap`` every sample pays for it: ~75 % of the kernel's time
            on 8 cables). False: return the clipped minimum-norm distribution there (what
            ``rollout._distribute`` commands: in the box, not the best fit), for callers that
            refit only the infeasible samples, e.g. ``batching.masked_map`` of this function
            with ``fallback=True`` over ``~feasible`` (the Newton loop does not run for
            infeasible samples, so that pass costs the fit alone).

    Returns:
        :class:`Distribution`. With exactly three live cables and the 3x3 solution within the
        bounds, ``tau`` is that solution (as ``rollout._distribute``). Infeasible:
        ``feasible=False`` and ``shortfall > 0`` (the fallback's misfit).
    """
    u, lo, hi, w, scale, alive_f, valid = _prepare(robot, r, a, alive)
    dtype = u.dtype
    mid = 0.5 * (lo + hi)
    feasible = valid & _in_zonotope(u, lo, hi, w, scale)

    sg = jax.lax.stop_gradient
    tol = STOP_RTOL_EPS * _eps(dtype) * sg(scale)
    lam_s, reg = _newton(
        sg(u), sg(lo), sg(hi), sg(mid), sg(w), alive_f, feasible, tol, NEWTON_ITERS
    )
    # Implicit derivative through one Newton step whose value is cancelled (module docstring).
    z = mid + matvec(u, lam_s)
    free = sg(((z > lo) & (z < hi)).astype(dtype))
    step = solve3(weighted_gram(free, u) + reg, w - vecmat(jnp.clip(z, lo, hi), u))
    lam = lam_s + (step - sg(step))
    tau = jnp.clip(mid + matvec(u, lam), lo, hi)
    if fallback:
        tau = jnp.where(feasible, tau, _facet_fit(u, lo, hi, w, tau))
    return _finish(tau, w, u, feasible, scale, lam)


class _LP(NamedTuple):
    a: jax.Array  # (R, m) row coefficients (rows in newtons)
    cost: jax.Array  # (m,) minimised: f'_y + TIE f'_x (up to a constant)
    lb: jax.Array  # (m + R,) bounds of the tensions, then of the rows
    ub: jax.Array
    scale: jax.Array  # () force scale [N]


def _connect_lp_data(robot, r, v, d, y, zp, alive_f, actuator: bool):
    r"""The LP of :func:`connect_lp_general` as rows over the ``m`` tensions (module docstring)."""
    u, length, on = _unit_rows(robot.anchors, r)
    mg = robot.mass * robot.gravity
    lo, hi = robot.tau_min * alive_f, robot.tau_max * alive_f
    su, sd, sy = matvec(u, zp), matvec(u, d), matvec(u, y)
    big = jnp.sum(hi) + safe_sqrt(mdot(mg, mg)) + 1.0  # above any |f'_x| the box allows
    # Rows f'_z = 0 (equality) and f'_x >= 0 (with a redundant upper bound: all boxed).
    b_eq, b_x = -mdot(zp, mg), -mdot(d, mg)
    rows = [(su * alive_f)[None, :], (sd * alive_f)[None, :]]
    row_lo = [b_eq[None], b_x[None]]
    row_hi = [b_eq[None], (b_x + big)[None]]
    if actuator:
        k = robot.jm / robot.rho
        uv = matvec(u, v)
        c_lo, c_hi = speed_torque_bounds(
            robot.c_min, robot.c_max, robot.omega_0, robot.p_max, motor_speed(robot.rho, uv)
        )
        udot_v = -(mdot(v, v) - uv * uv) / length  # u'.v (eq. 13)
        kappa = k * udot_v + robot.b / robot.rho * uv
        ug = matvec(u, robot.gravity)
        # c_l in [c_lo, c_hi]  <=>  tau_l + (k_l/(m rho_l)) u_l.S tau in [P_l, Q_l] (newtons).
        gram = mdot(u[:, None, :], u[None, :, :])  # (m, m): u_l . u_j
        coef = (k / (robot.mass * robot.rho))[:, None] * gram * alive_f[None, :]
        eye = jnp.eye(robot.n_cables, dtype=r.dtype)
        rows.append((eye + coef) * alive_f[:, None])
        # A dead cable's motor is decoupled: no torque row (0 in [-1, 1]).
        row_lo.append(jnp.where(alive_f > 0, (-c_hi - kappa - k * ug) / robot.rho, -1.0))
        row_hi.append(jnp.where(alive_f > 0, (-c_lo - kappa - k * ug) / robot.rho, 1.0))
    a = jnp.concatenate(rows)
    lb = jnp.concatenate([lo] + row_lo)
    ub = jnp.concatenate([hi] + row_hi)
    cost = (sy + TIE * sd) * alive_f
    scale = jnp.max(hi) + safe_sqrt(mdot(mg, mg))
    return _LP(a, cost, lb, ub, scale), u, on


def _dual_simplex(lp: _LP, iters: int):
    r"""Bounded dual simplex on ``min cost . tau`` s.t. ``A tau = s``, boxes on ``tau`` and ``s``.

    Returns ``(basis (R,), at_upper (n,), done, infeasible, tableau)`` (no gradient)."""
    a, cost, lb, ub = lp.a, lp.cost, lp.lb, lp.ub
    n_rows, m = a.shape
    n = m + n_rows
    dtype = a.dtype
    piv_tol = _pivot_tol(dtype)
    ptol = _lp_rtol(dtype) * lp.scale
    fixed = ub <= lb
    tab0 = jnp.concatenate([-a, jnp.eye(n_rows, dtype=dtype)], axis=1)  # B^-1 [A, -I], B = -I
    dc0 = jnp.concatenate([cost, jnp.zeros((n_rows,), dtype)])  # reduced costs (minimise)
    basis0 = jnp.arange(m, n, dtype=jnp.int32)
    at_up0 = jnp.concatenate([cost < 0, jnp.zeros((n_rows,), bool)])  # dual feasible start
    cols = jnp.arange(n, dtype=jnp.int32)

    def body(carry):
        it, tab, dc, basis, at_up, done, infeas = carry
        is_basic = jnp.any(basis[:, None] == cols[None, :], axis=0)
        x_n = jnp.where(is_basic, 0.0, jnp.where(at_up, ub, lb))
        x_b = -matvec(tab, x_n)
        below, above = lb[basis] - x_b, x_b - ub[basis]
        viol = jnp.maximum(below, above)
        rr = jnp.argmax(viol)
        optimal = viol[rr] <= ptol
        to_low = below[rr] >= above[rr]
        row = tab[rr]
        alpha = jnp.where(to_low, -row, row)
        elig = ~is_basic & ~fixed & ((~at_up & (alpha > piv_tol)) | (at_up & (alpha < -piv_tol)))
        ratio = jnp.where(elig, jnp.abs(dc) / jnp.where(elig, jnp.abs(alpha), 1.0), jnp.inf)
        rmin = jnp.min(ratio)
        near = elig & (ratio <= rmin + 1e3 * _eps(dtype) * (1.0 + rmin))
        q = jnp.argmax(jnp.where(near, jnp.abs(alpha), -1.0))
        none = ~jnp.any(elig)
        go = ~done & ~optimal & ~none
        piv = jnp.where(go, row[q], 1.0)
        new_row = row / piv
        new_tab = tab - tab[:, q][:, None] * new_row[None, :]
        new_tab = jnp.where((jnp.arange(n_rows) == rr)[:, None], new_row[None, :], new_tab)
        new_dc = dc - dc[q] * new_row
        leaving = basis[rr]
        new_at_up = at_up.at[leaving].set(~to_low)
        new_basis = basis.at[rr].set(q.astype(jnp.int32))
        tab = jnp.where(go, new_tab, tab)
        dc = jnp.where(go, new_dc, dc)
        at_up = jnp.where(go, new_at_up, at_up)
        basis = jnp.where(go, new_basis, basis)
        infeas = infeas | (~done & ~optimal & none)
        done = done | optimal | none
        return it + 1, tab, dc, basis, at_up, done, infeas

    def cond(carry):
        return ~carry[5] & (carry[0] < iters)

    # A while loop: under vmap the batch stops when its last LP is done (at most ``iters``).
    init = (jnp.zeros((), jnp.int32), tab0, dc0, basis0, at_up0) + (jnp.zeros((), bool),) * 2
    _, tab, _, basis, at_up, done, infeas = jax.lax.while_loop(cond, body, init)
    # One last optimality check: the loop may have ended on its final pivot.
    is_basic = jnp.any(basis[:, None] == cols[None, :], axis=0)
    x_n = jnp.where(is_basic, 0.0, jnp.where(at_up, ub, lb))
    x_b = -matvec(tab, x_n)
    viol = jnp.max(jnp.maximum(lb[basis] - x_b, x_b - ub[basis]))
    done = done | (viol <= ptol)
    return basis, at_up, done, infeas, tab


def connect_lp_general(
    robot: CableRobot, r, v, sp, broken_mask, *, actuator: bool = True
) -> Connect:
    r"""The connecting-path LP (eq. 18, our reading) for any number (>= 3) of live cables.

    The LP of :func:`jaxcable.recovery.connecting.connect_lp` (same objective, constraints and
    tie-break ``TIE``) over the live tensions, solved exactly by a bounded dual simplex (module
    docstring).

    Args:
        robot: the robot (``m`` cables).
        r, v: ``(3,)`` position [m] and velocity [m/s] at which the torque rows are evaluated.
        sp: ``(3,)`` the safe pose [m] (the frame's ``x'`` points at it).
        broken_mask: ``(m,)`` bool or 0/1 mask of the broken cables (may be traced; a concrete
            mask leaving fewer than 3 live cables raises :class:`~jaxcable.errors.InputError`).
        actuator: include the torque rows (static).

    Returns:
        :class:`~jaxcable.recovery.connecting.Connect`: ``force`` (3,) the total force [N]
        (``f'_z = 0``), ``tau`` (m,) tensions [N] (zero on broken cables), ``ok`` the LP was
        feasible and the final basis certified, ``angle`` pi/2, ``fallback`` False. Where not
        ``ok``: force and tensions zero (NaN-free).
    """
    m = robot.n_cables
    broken = _mask(broken_mask, m, "broken_mask")
    _check_live(~broken, m, "broken_mask")
    r, v, sp = (jnp.asarray(x) for x in (r, v, sp))
    dtype = jnp.result_type(r.dtype, v.dtype, sp.dtype, robot.anchors.dtype)
    r, v, sp = (x.astype(dtype) for x in (r, v, sp))
    alive_f = (~broken).astype(dtype)
    d, y, zp, _ = moving_frame(r, v, sp)
    lp, u, on = _connect_lp_data(robot, r, v, d, y, zp, alive_f, actuator)
    n_rows = lp.a.shape[0]
    sg = jax.lax.stop_gradient
    basis, at_up, done, infeas, tab = _dual_simplex(
        jax.tree_util.tree_map(sg, lp), SIMPLEX_ITERS_PER_ROW * n_rows
    )

    # Refine the basic solution against the original rows, B x_B = -N x_N with M = [A, -I]
    # (B^-1 = -tab[:, m:]); the second step is the differentiable one (module docstring).
    full = jnp.concatenate([lp.a, -jnp.eye(n_rows, dtype=dtype)], axis=1)  # (R, n)
    n = m + n_rows
    cols = jnp.arange(n, dtype=jnp.int32)
    onehot_b = (basis[:, None] == cols[None, :]).astype(dtype)  # (R, n)
    is_basic = jnp.sum(onehot_b, axis=0) > 0
    x_n = jnp.where(is_basic, 0.0, jnp.where(at_up, lp.ub, lp.lb))
    binv = sg(-tab[:, m:])
    x_b = sg(-matvec(tab, x_n))

    def refine(x_b, x_n):
        x = x_n + vecmat(x_b, onehot_b)
        return x_b - matvec(binv, matvec(full, x))

    x_b = sg(refine(x_b, sg(x_n)))
    x_b = refine(x_b, x_n)
    x = x_n + vecmat(x_b, onehot_b)

    # Certificates on the refined basis: primal bounds, and dual signs of the reduced costs.
    tol = _lp_rtol(dtype) * lp.scale
    primal_ok = jnp.all((x >= lp.lb - tol) & (x <= lp.ub + tol))
    cost_full = jnp.concatenate([lp.cost, jnp.zeros((n_rows,), dtype)])
    yv = vecmat(matvec(onehot_b, cost_full), binv)  # y^T = c_B^T B^-1
    red = cost_full - vecmat(yv, full)
    dtol = _lp_rtol(dtype) * (1.0 + jnp.max(jnp.abs(lp.cost)))
    fixed = lp.ub <= lp.lb
    dual_ok = jnp.all(is_basic | fixed | jnp.where(at_up, red <= dtol, red >= -dtol))
    spans = _det3(weighted_gram(alive_f, u)) > _span_tol(dtype)
    valid = spans & ~jnp.any(~broken & on)
    ok = done & ~infeas & primal_ok & dual_ok & valid

    tau = jnp.where(ok, x[:m] * alive_f, 0.0)
    f = vecmat(tau, u) + robot.mass * robot.gravity
    force = jnp.where(ok, mdot(d, f) * d + mdot(y, f) * y, 0.0 * d)
    return Connect(
        force=force,
        tau=tau,
        ok=ok,
        angle=jnp.asarray(jnp.pi / 2, dtype),
        fallback=jnp.zeros((), bool),
    )
