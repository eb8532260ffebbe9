r"""Exact solvers for the acceleration-limit LP (eqs. 20-22), one sample each.

Both return the LP optimum, not an iterative approximation:

* :func:`limits_three` (3 live cables). The equality ``S tau = m (a d - g)`` pins
  ``tau(a) = t_0 + t_1 a`` with ``t_0 = -m S^{-1} g``, ``t_1 = m S^{-1} d``, so every tension
  and torque row is affine in ``a`` and the limits are the interval where all rows hold.
* :func:`limits_zonotope` (any ``k >= 3`` live cables). For fixed ``a`` the admissible tensions
  form a box ``[lo(a), hi(a)]`` (see :mod:`jaxcable.limits.problem`), and ``a`` is feasible iff
  ``p(a) = m (a d - g)`` lies in the zonotope ``S [lo(a), hi(a)]`` (the tension-to-force map of
  the paper's "geometric WEC", ref. [15]). A zonotope whose generators span R^3 is the
  intersection of the slabs normal to ``n_ij = u_i x u_j`` over all pairs,

  .. math::
      \sum_l \min(\sigma_l lo_l, \sigma_l hi_l) \le n_{ij} \cdot p(a)
      \le \sum_l \max(\sigma_l lo_l, \sigma_l hi_l),\qquad \sigma_l = n_{ij}\cdot u_l,

  (exact also for zero-width generators, by monotonicity in the widths). ``lo_l`` and ``hi_l``
  are piecewise linear with one kink each, so between consecutive kinks (at most ``2k`` of
  them) every condition is affine in ``a``: on each of those segments the feasible set is an
  interval found in closed form, and the limits are the extreme ends over the segments.
  Cost: ``(2k + 1) * (k + k(k-1))`` affine rows per sample.

Feasibility tolerance: rows are compared with ``lower <= upper + FEAS_RTOL (1 + |a|)``, with
``FEAS_RTOL`` a few hundred ulps of the working dtype (ties at a single feasible ``a`` survive
rounding); a row with zero slope must hold exactly.

Gradients: the result is a root ``-c_0 / c_1`` of one active row, a smooth function of every
input away from active-set changes (where it has a kink and the gradient is one-sided).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from jaxcable._small import cross3, dot3, reduce_last
from jaxcable.limits.problem import LineProblem


def _feas_rtol(dtype) -> float:
    # 256 ulps: far above the rounding of the O(10)-term sums that build a row, far below any
    # tolerance a user would call "feasible" (HiGHS itself uses 1e-7 on the constraints).
    return 256 * float(jnp.finfo(dtype).eps)


def interval_from_rows(
    c0: Sequence[jax.Array],
    c1: Sequence[jax.Array],
    scales: Sequence[tuple[jax.Array, jax.Array] | None] | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""The set ``{a : c0_j + c1_j a >= 0 for all rows j}``.

    ``c0`` and ``c1`` are sequences of blocks of rows (rows along each block's last axis; a
    block is not concatenated with the others: keeping blocks apart lets XLA fuse the whole
    reduction into one elementwise loop, measured ~2x faster than concatenating first).

    Returns ``(lower, upper, nonempty)``: ``lower = max_{c1 > 0} (-c0/c1)``,
    ``upper = min_{c1 < 0} (-c0/c1)`` (infinite where no row bounds that side); rows with zero
    slope (to rounding, relative to the block) must hold to rounding. ``scales``, if given,
    holds per block bounds ``(max |c0|, max |c1|)`` used for those rounding levels instead of
    the block's maxima (cheaper where the caller knows them), or None for a block to use its
    maxima. Divisions are guarded (double where: finite gradients).
    """
    lowers, uppers, flats = [], [], []
    scales = [None] * len(c0) if scales is None else scales
    for b0, b1, scale in zip(c0, c1, scales, strict=True):
        rtol = _feas_rtol(b0.dtype)
        # A slope at rounding level of the block's largest is a flat row: its "root" would be
        # noise over noise (rows that cancel exactly on paper keep ~1e-17 slopes once XLA
        # contracts them into FMAs), and a real root that far out (~1e13 times the block's
        # scale) is beyond any acceleration of interest.
        s0, s1 = (
            scale
            if scale is not None
            else (reduce_last(jnp.maximum, jnp.abs(b0)), reduce_last(jnp.maximum, jnp.abs(b1)))
        )
        zero = jnp.abs(b1) <= rtol * s1[..., None]
        pos = (b1 > 0) & ~zero
        neg = (b1 < 0) & ~zero
        root = -b0 / jnp.where(zero, 1.0, b1)
        lowers.append(reduce_last(jnp.maximum, jnp.where(pos, root, -jnp.inf)))
        uppers.append(reduce_last(jnp.minimum, jnp.where(neg, root, jnp.inf)))
        c0_tol = rtol * s0[..., None]
        flats.append(reduce_last(jnp.logical_and, jnp.where(zero, b0 >= -c0_tol, True)))
    lower = functools.reduce(jnp.maximum, lowers)
    upper = functools.reduce(jnp.minimum, uppers)
    flat_ok = functools.reduce(jnp.logical_and, flats)
    scale = 1.0 + jnp.where(jnp.isfinite(lower), jnp.abs(lower), 0.0)
    scale = scale + jnp.where(jnp.isfinite(upper), jnp.abs(upper), 0.0)
    nonempty = flat_ok & (lower <= upper + _feas_rtol(lower.dtype) * scale)
    return lower, upper, nonempty


def limits_three(p: LineProblem, actuator: bool) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits with exactly three live cables (closed form, see module docstring).

    Returns ``(a_min, a_max, feasible)`` with NaN limits where infeasible. Poses where the
    three live cables are coplanar (``|det S| <= DET_TOL``) are infeasible.
    """
    u1, u2, u3 = p.u[0], p.u[1], p.u[2]
    # Rows of S^{-1} are the cofactor vectors over det S (cheaper than a 3x3 solve under vmap).
    c23, c31, c12 = cross3(u2, u3), cross3(u3, u1), cross3(u1, u2)
    det = dot3(u1, c23)
    det_tol = 1e3 * float(jnp.finfo(det.dtype).eps)
    regular = jnp.abs(det) > det_tol
    inv = jnp.stack([c23, c31, c12]) / jnp.where(regular, det, 1.0)
    t0 = -p.mass * dot3(inv, p.gravity)
    t1 = p.mass * dot3(inv, p.d)
    c0 = [t0 - p.tau_min, p.tau_max - t0]
    c1 = [t1, -t1]
    if actuator:
        # c(a) = -rho (t0 + t1 a) - e a - kappa, rows c - c_min >= 0 and c_max - c >= 0.
        ca0 = -p.rho * t0 - p.kappa
        ca1 = -p.rho * t1 - p.e
        c0 += [ca0 - p.c_min, p.c_max - ca0]
        c1 += [ca1, -ca1]
    lower, upper, ok = interval_from_rows(c0, c1)
    ok = ok & regular & p.valid
    nan = jnp.asarray(jnp.nan, lower.dtype)
    return jnp.where(ok, lower, nan), jnp.where(ok, upper, nan), ok


def limits_four(p: LineProblem, actuator: bool) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits with exactly four live cables (one-dimensional tension null space).

    ``S`` (3 x 4) has the null vector ``n_l = (-1)^l det(S without column l)`` (Cramer), so
    every solution of ``S tau = m (a d - g)`` is ``tau = t_0 + t_1 a + lambda n`` with the
    minimum-norm particular solution ``t = S^T (S S^T)^{-1} m (a d - g)``
    (``det(S S^T) = |n|^2`` by Cauchy-Binet). Each cable gives lower and upper bounds on
    ``lambda n_l``: ``lo_l(a) <= t_l(a) + lambda n_l <= hi_l(a)`` (two rows each side with
    actuator dynamics, one without). Eliminating ``lambda`` (Fourier-Motzkin: every lower
    bound on ``lambda`` below every upper bound, multiplied through by ``|n_l| |n_l'|``)
    leaves 64 (16 without torque rows) rows affine in ``a``: the exact interval.

    Returns ``(a_min, a_max, feasible)``; NaN limits where infeasible or where the live cables
    do not span R^3.
    """
    u = p.u
    dtype = u.dtype
    u0, u1, u2, u3 = u[0], u[1], u[2], u[3]
    c01, c12, c23 = cross3(u0, u1), cross3(u1, u2), cross3(u2, u3)
    # n_l = (-1)^l det(S without column l), det(a, b, c) = a . (b x c).
    n = jnp.stack([dot3(u1, c23), -dot3(u0, c23), dot3(u3, c01), -dot3(u0, c12)])
    gram = jnp.sum(n * n)
    regular = gram > 1e3 * float(jnp.finfo(dtype).eps)
    # (S S^T)^{-1} by the adjugate; S S^T = sum_l u_l u_l^T.
    m_ = functools.reduce(jnp.add, [u[i][:, None] * u[i][None, :] for i in range(4)])
    adj = jnp.stack([cross3(m_[1], m_[2]), cross3(m_[2], m_[0]), cross3(m_[0], m_[1])])
    minv = adj / jnp.where(regular, gram, 1.0)
    w0 = -p.mass * p.gravity
    w1 = p.mass * p.d
    t0 = dot3(u, dot3(minv, w0)[None, :])
    t1 = dot3(u, dot3(minv, w1)[None, :])
    # Rows  n_l lambda + (a0 + a1 a) >= 0  (A: tau_l above its lower bounds) and
    #      -n_l lambda + (b0 + b1 a) >= 0  (B: tau_l below its upper bounds).
    a0 = [t0 - p.tau_min]
    a1 = [t1]
    b0 = [p.tau_max - t0]
    b1 = [-t1]
    if actuator:
        big_p = (-p.c_max - p.kappa) / p.rho
        big_q = (-p.c_min - p.kappa) / p.rho
        q = -p.e / p.rho
        a0.append(t0 - big_p)
        a1.append(t1 - q)
        b0.append(big_q - t0)
        b1.append(q - t1)
    a0, a1, b0, b1 = (jnp.stack(x, axis=-1) for x in (a0, a1, b0, b1))  # (4, R)
    # Sort each cable's rows into lower / upper bounds on lambda by the sign of n_l.
    pos = (n >= 0)[:, None]
    low0, low1 = jnp.where(pos, a0, b0), jnp.where(pos, a1, b1)
    up0, up1 = jnp.where(pos, b0, a0), jnp.where(pos, b1, a1)
    an = jnp.abs(n)

    # Lower bounds |n_l| lambda + f_low(l) >= 0, upper bounds -|n_l'| lambda + f_up(l') >= 0;
    # eliminating lambda: |n_l'| f_low(l) + |n_l| f_up(l') >= 0 for all l != l' (indices
    # l, l', row of l, row of l'). A cable with n_l = 0 thus gets f >= 0 through its partners.
    pairs = list(itertools.permutations(range(4), 2))  # static: slices, not gathers

    def combine(low, up):
        return jnp.stack(
            [an[j] * low[i][:, None] + an[i] * up[j][None, :] for i, j in pairs]
        )  # (12, R, R)

    # For l = l' the combination is the cable's own box lo_l <= hi_l, written directly: the
    # t_l terms cancel exactly, and left to the compiler (FMA contraction) the cancellation
    # leaves ~1e-17 slopes that corrupted reverse-mode gradients under jit.
    own0 = [p.tau_max - p.tau_min]
    own1 = [jnp.zeros_like(t0)]
    if actuator:
        own0 += [big_q - big_p, big_q - p.tau_min, p.tau_max - big_p]
        own1 += [jnp.zeros_like(t0), q, -q]
    c0 = [combine(low0, up0).reshape(-1), jnp.stack(own0, axis=-1).reshape(-1)]
    c1 = [combine(low1, up1).reshape(-1), jnp.stack(own1, axis=-1).reshape(-1)]
    # Bounds on |c0| and |c1| over the eliminated rows (their rounding levels); the own rows,
    # 4 per cable and exact as written, use their block's maxima.
    big = reduce_last(jnp.maximum, an)
    s0 = 2 * big * reduce_last(jnp.maximum, jnp.abs(jnp.concatenate([a0, b0], axis=-1)).reshape(-1))
    s1 = 2 * big * reduce_last(jnp.maximum, jnp.abs(jnp.concatenate([a1, b1], axis=-1)).reshape(-1))
    lower, upper, ok = interval_from_rows(c0, c1, [(s0, s1), None])
    feasible = ok & regular & p.valid
    nan = jnp.asarray(jnp.nan, dtype)
    return jnp.where(feasible, lower, nan), jnp.where(feasible, upper, nan), feasible


def _pairs(k: int) -> tuple[jax.Array, jax.Array]:
    i, j = zip(*itertools.combinations(range(k), 2), strict=True)
    return jnp.array(i), jnp.array(j)


def _pieces(p: LineProblem) -> tuple[jax.Array, ...]:
    r"""The affine pieces of every ``lo_l(a)``, ``hi_l(a)`` between consecutive kinks.

    Returns ``lo0, lo1, hi0, hi1`` of shape ``(G, k)``, ``G = 2k + 1``: on piece ``g``,
    ``lo_l = lo0 + lo1 a`` and ``hi_l = hi0 + hi1 a``. Piece 0 is the one at ``a -> -inf``;
    piece ``t + 1`` (``t + k + 1``) the one just right of the lower (upper) kink of cable
    ``t``. Every segment between kinks starts at a kink or at ``-inf``, so this lists all
    pieces without sorting the kinks. The choice at a kink is made by the slope, exactly.
    """
    k = p.u.shape[0]
    big_p = (-p.c_max - p.kappa) / p.rho  # torque row as a lower tension bound, P_l + q_l a
    big_q = (-p.c_min - p.kappa) / p.rho  # ... as an upper tension bound, Q_l + q_l a
    q = -p.e / p.rho
    q_zero = q == 0
    q_safe = jnp.where(q_zero, 1.0, q)
    x_lo = jnp.where(q_zero, 0.0, (p.tau_min - big_p) / q_safe)  # kinks of lo_l
    x_hi = jnp.where(q_zero, 0.0, (p.tau_max - big_q) / q_safe)  # kinks of hi_l
    x = jnp.concatenate([x_lo, x_hi])[:, None]  # (2k, 1) evaluation points
    # Torque piece active just right of x (ties broken by the slope).
    v_lo = big_p[None, :] + q[None, :] * x - p.tau_min[None, :]
    v_hi = big_q[None, :] + q[None, :] * x - p.tau_max[None, :]
    lo_t = (v_lo > 0) | ((v_lo == 0) & (q[None, :] > 0))
    hi_t = (v_hi < 0) | ((v_hi == 0) & (q[None, :] < 0))
    # At its own kink a cable's choice is the slope's alone (rounding must not decide it).
    own = jnp.eye(k, dtype=bool)
    none = jnp.zeros((k, k), bool)
    lo_own = jnp.concatenate([own, none])
    hi_own = jnp.concatenate([none, own])
    lo_t = jnp.where(lo_own & ~q_zero[None, :], q[None, :] > 0, lo_t)
    hi_t = jnp.where(hi_own & ~q_zero[None, :], q[None, :] < 0, hi_t)
    # Piece at a -> -inf.
    lo_inf = jnp.where(q_zero, big_p >= p.tau_min, q < 0)
    hi_inf = jnp.where(q_zero, big_q <= p.tau_max, q > 0)
    lo_t = jnp.concatenate([lo_inf[None, :], lo_t])
    hi_t = jnp.concatenate([hi_inf[None, :], hi_t])
    zero = jnp.zeros_like(q)[None, :]
    lo0 = jnp.where(lo_t, big_p[None, :], p.tau_min[None, :])
    lo1 = jnp.where(lo_t, q[None, :], zero)
    hi0 = jnp.where(hi_t, big_q[None, :], p.tau_max[None, :])
    hi1 = jnp.where(hi_t, q[None, :], zero)
    return lo0, lo1, hi0, hi1


def limits_zonotope(p: LineProblem, actuator: bool) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits for any number ``k >= 3`` of live cables (zonotope slabs, see module).

    Every row (slab side or ``hi_l - lo_l >= 0``) is concave in ``a`` (``hi`` is concave,
    ``lo`` convex), so its feasible set is the intersection of the half-lines of the affine
    extensions of its pieces: all pieces' rows go into one pool and a single interval
    computation gives the exact limits, with no sort and no per-segment bookkeeping.

    Returns ``(a_min, a_max, feasible)`` with NaN limits where infeasible. Poses where the live
    cables do not span R^3 are infeasible.
    """
    u = p.u
    k = u.shape[0]
    dtype = u.dtype
    ii, jj = _pairs(k)
    normals = cross3(u[ii], u[jj])  # (P, 3), P = k (k - 1) / 2
    normals = jnp.concatenate([normals, -normals])  # both sides of every slab
    sigma = dot3(normals[:, None, :], u[None, :, :])  # (2P, k)
    spans = reduce_last(jnp.maximum, jnp.abs(sigma[: len(ii)]).reshape(-1))
    spans = spans > 1e3 * float(jnp.finfo(dtype).eps)
    sig_p = jnp.maximum(sigma, 0.0)
    sig_m = jnp.maximum(-sigma, 0.0)
    np0 = -p.mass * dot3(normals, p.gravity)  # n . p(a) = np0 + np1 a,  p(a) = m (a d - g)
    np1 = p.mass * dot3(normals, p.d)

    if actuator:
        lo0, lo1, hi0, hi1 = _pieces(p)
    else:
        lo0, hi0 = p.tau_min[None, :], p.tau_max[None, :]
        lo1 = hi1 = jnp.zeros_like(lo0)

    # Upper support of the box along each normal: sum_l max(sigma lo_l, sigma hi_l).
    def support(c_hi, c_lo):
        terms = [sig_p[None, :, l] * c_hi[:, l, None] - sig_m[None, :, l] * c_lo[:, l, None]
                 for l in range(k)]  # fmt: skip
        return functools.reduce(jnp.add, terms)  # (G, 2P)

    c0 = [(support(hi0, lo0) - np0[None, :]).reshape(-1), (hi0 - lo0).reshape(-1)]
    c1 = [(support(hi1, lo1) - np1[None, :]).reshape(-1), (hi1 - lo1).reshape(-1)]
    lower, upper, ok = interval_from_rows(c0, c1)
    feasible = ok & spans & p.valid
    nan = jnp.asarray(jnp.nan, dtype)
    return jnp.where(feasible, lower, nan), jnp.where(feasible, upper, nan), feasible
