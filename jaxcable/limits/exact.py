r"""Exact solvers for the acceleration-limit LP (eqs. 20-22), one sample each.

All three return the LP optimum, not an iterative approximation:

* :func:`limits_three` (3 live cables). The equality ``S tau = m (a d - g)`` pins
  ``tau(a) = t_0 + t_1 a`` with ``t_0 = -m S^{-1} g``, ``t_1 = m S^{-1} d``, so every tension
  and torque row is affine in ``a`` and the limits are the interval where all rows hold.
* :func:`limits_four` (4 live cables): Fourier-Motzkin elimination on the one-dimensional
  null space of ``S`` (its docstring has the maths).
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

``actuator``: a Python bool (the torque rows in or out of the program), or a traced boolean
scalar shared by the batch (the planning variant as data, :func:`jaxcable.limits.api.
planning_limits`): then the torque rows are in the program, and where ``actuator`` is False
each is replaced by a copy of a tension row (a duplicate row moves neither end of the interval
nor the rounding scales), so that one program holds both variants' LPs for the price of one.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.limits.problem import LineProblem, stacked
from jaxcable.model.vectors import chain, cross3, dot3, reduce_last, vcross, vdot


def actuator_flag(actuator) -> bool | None:
    r"""``actuator`` as a Python bool, or None where it is data (a traced or array boolean:
    the rows of both variants are built and selected, see the module docstring)."""
    if isinstance(actuator, (bool, np.bool_)):
        return bool(actuator)
    return None


def pick_actuator(actuator, on, off):
    r"""``on`` where the actuator rows apply (static True, or data True), else ``off``."""
    flag = actuator_flag(actuator)
    if flag is not None:
        return on if flag else off
    return jax.tree_util.tree_map(lambda a, b: jnp.where(actuator, a, b), on, off)


def _feas_rtol(dtype) -> float:
    # 256 ulps: far above the rounding of the O(10)-term sums that build a row, far below any
    # tolerance a user would call "feasible" (HiGHS itself uses 1e-7 on the constraints).
    return 256 * float(jnp.finfo(dtype).eps)


def _row_masks(b0, b1, scales, guard: bool = True):
    """Per row: (bounds below, bounds above, flat, holds, root) with the tolerance rule of
    :func:`interval_from_rows`. ``guard=False`` skips the zero-slope guard of the division
    (the primal pass: inf/nan there is masked out and never differentiated)."""
    rtol = _feas_rtol(b0.dtype)
    zero = b1 == 0 if scales is None else jnp.abs(b1) <= rtol * scales[1]
    hold = b0 >= 0 if scales is None else b0 >= -rtol * scales[0]
    root = -b0 / (jnp.where(zero, 1.0, b1) if guard else b1)
    return (b1 > 0) & ~zero, (b1 < 0) & ~zero, zero, hold, root


@jax.custom_jvp
def _bounds(c0, c1, scales):
    """``(lower, upper, flat_ok)`` of :func:`interval_from_rows` (``flat_ok`` as 0/1 float)."""
    lowers, uppers, flats = [], [], []
    for b0, b1 in zip(c0, c1, strict=True):
        pos, neg, zero, hold, root = _row_masks(b0, b1, scales, guard=False)
        low = jnp.where(pos, root, -jnp.inf)
        up = jnp.where(neg, root, jnp.inf)
        flat = hold | ~zero
        if b0.ndim:
            low, up = reduce_last(jnp.maximum, low), reduce_last(jnp.minimum, up)
            flat = reduce_last(jnp.logical_and, flat)
        lowers.append(low)
        uppers.append(up)
        flats.append(flat)
    flat_ok = chain(jnp.logical_and, flats)
    return chain(jnp.maximum, lowers), chain(jnp.minimum, uppers), flat_ok.astype(b0.dtype)


@_bounds.defjvp
def _bounds_jvp(primals, tangents):
    r"""Only the active row's root moves: ``d(-c0/c1) = (-dc0 c1 + c0 dc1) / c1^2`` there.

    The rows are stacked here, in the derivative only: differentiating the unrolled scalar
    chains instead made XLA:CPU take ~45 s to compile the gradient of the 4-live kernel.
    """
    c0, c1, scales = primals
    dc0, dc1, _ = tangents
    out = _bounds(c0, c1, scales)

    def flat(rows):
        return jnp.concatenate([jnp.reshape(x, (-1,)) for x in rows])

    b0, b1, t0, t1 = flat(c0), flat(c1), flat(dc0), flat(dc1)
    pos, neg, zero, _, root = _row_masks(b0, b1, scales)
    safe = jnp.where(zero, 1.0, b1)
    droot = (-t0 * safe + b0 * t1) / (safe * safe)

    def active(mask, values, lowest):
        i = (
            jnp.argmax(jnp.where(mask, values, -jnp.inf))
            if not lowest
            else jnp.argmin(jnp.where(mask, values, jnp.inf))
        )
        return jnp.where(jnp.any(mask), droot[i], 0.0)

    return out, (active(pos, root, False), active(neg, root, True), jnp.zeros_like(out[2]))


def interval_from_rows(
    c0: Sequence[jax.Array],
    c1: Sequence[jax.Array],
    scales: tuple[jax.Array, jax.Array] | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""The set ``{a : c0_j + c1_j a >= 0 for all rows j}``.

    ``c0`` and ``c1`` are lists of rows: each entry a scalar (one row) or an array whose last
    axis holds a block of rows. Scalar rows are reduced by elementwise chains (they fuse into
    one loop under ``vmap``; see :mod:`jaxcable._small`), blocks by :func:`reduce_last`.

    Returns ``(lower, upper, nonempty)``: ``lower = max_{c1 > 0} (-c0/c1)``,
    ``upper = min_{c1 < 0} (-c0/c1)`` (infinite where no row bounds that side); rows with zero
    slope must hold. Both are judged at rounding level: with ``scales = (s0, s1)``, bounds on
    ``|c0|`` and ``|c1|`` (default: the rows' maxima), "zero slope" means
    ``|c1| <= FEAS_RTOL s1`` and "hold" ``c0 >= -FEAS_RTOL s0``. Rows that are flat on paper
    keep ~1e-17 slopes once XLA contracts them into FMAs, and XLA may recompute such a value in
    two fusions with different signs (seen: a row counted as a lower bound with the root of an
    upper one); their "root" is noise over noise, and a real root that far out (~1e13 times the
    scale) is beyond any acceleration of interest. The derivative is that of the active row's
    root (custom JVP; exact away from active-set changes). Divisions are guarded (finite
    gradients).
    """
    if scales is None:
        scales = tuple(
            chain(
                jnp.maximum,
                [reduce_last(jnp.maximum, jnp.abs(x)) if x.ndim else jnp.abs(x) for x in rows],
            )
            for rows in (c0, c1)
        )
    lower, upper, flat_ok = _bounds(list(c0), list(c1), scales)
    scale = 1.0 + jnp.where(jnp.isfinite(lower), jnp.abs(lower), 0.0)
    scale = scale + jnp.where(jnp.isfinite(upper), jnp.abs(upper), 0.0)
    nonempty = (flat_ok > 0) & (lower <= upper + _feas_rtol(lower.dtype) * scale)
    return lower, upper, nonempty


def _finish(lower, upper, ok):
    nan = jnp.asarray(jnp.nan, lower.dtype)
    return jnp.where(ok, lower, nan), jnp.where(ok, upper, nan), ok


def _torque_bounds(p: LineProblem, l: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Torque rows of cable ``l`` as tension bounds ``P_l + q_l a <= tau_l <= Q_l + q_l a``."""
    big_p = (-p.c_max[l] - p.kappa[l]) / p.rho[l]
    big_q = (-p.c_min[l] - p.kappa[l]) / p.rho[l]
    return big_p, big_q, -p.e[l] / p.rho[l]


def limits_three(p: LineProblem, actuator) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits with exactly three live cables (closed form, see module docstring);
    ``actuator``: a bool or a traced boolean (module docstring).

    Returns ``(a_min, a_max, feasible)`` with NaN limits where infeasible. Poses where the
    three live cables are coplanar (``|det S| <= 1e3 eps``) are infeasible.
    """
    u1, u2, u3 = p.u
    # Rows of S^{-1} are the cofactor vectors over det S (cheaper than a 3x3 solve under vmap).
    cof = (vcross(u2, u3), vcross(u3, u1), vcross(u1, u2))
    det = vdot(u1, cof[0])
    regular = jnp.abs(det) > 1e3 * float(jnp.finfo(det.dtype).eps)
    det = jnp.where(regular, det, 1.0)
    c0, c1 = [], []
    for l in range(3):
        t0 = -p.mass * vdot(cof[l], p.gravity) / det
        t1 = p.mass * vdot(cof[l], p.d) / det
        tension = ([t0 - p.tau_min[l], p.tau_max[l] - t0], [t1, -t1])
        c0 += tension[0]
        c1 += tension[1]
        if actuator_flag(actuator) is not False:
            # c(a) = -rho (t0 + t1 a) - e a - kappa, rows c - c_min >= 0 and c_max - c >= 0.
            ca0 = -p.rho[l] * t0 - p.kappa[l]
            ca1 = -p.rho[l] * t1 - p.e[l]
            rows = ([ca0 - p.c_min[l], p.c_max[l] - ca0], [ca1, -ca1])
            torque = pick_actuator(actuator, rows, tension)
            c0 += torque[0]
            c1 += torque[1]
    lower, upper, ok = interval_from_rows(c0, c1)
    return _finish(lower, upper, ok & regular & p.valid)


def limits_four(p: LineProblem, actuator) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits with exactly four live cables (one-dimensional tension null space);
    ``actuator``: a bool or a traced boolean (module docstring).

    ``S`` (3 x 4) has the null vector ``n_l = (-1)^l det(S without column l)`` (Cramer), so
    every solution of ``S tau = m (a d - g)`` is ``tau = t_0 + t_1 a + lambda n`` with the
    minimum-norm particular solution ``t = S^T (S S^T)^{-1} m (a d - g)``
    (``det(S S^T) = |n|^2`` by Cauchy-Binet). Each cable gives lower and upper bounds on
    ``lambda n_l``: ``lo_l(a) <= t_l(a) + lambda n_l <= hi_l(a)`` (two rows each side with
    actuator dynamics, one without). Eliminating ``lambda`` (Fourier-Motzkin: every lower
    bound on ``lambda`` below every upper bound, multiplied through by ``|n_l| |n_l'|``)
    leaves 48 (12 without torque rows) rows affine in ``a``, plus each cable's own box
    ``lo_l <= hi_l``: the exact interval.

    Returns ``(a_min, a_max, feasible)``; NaN limits where infeasible or where the live cables
    do not span R^3.
    """
    u = p.u
    dtype = u[0][0].dtype
    c01, c12, c23 = vcross(u[0], u[1]), vcross(u[1], u[2]), vcross(u[2], u[3])
    # n_l = (-1)^l det(S without column l), det(a, b, c) = a . (b x c).
    n = (vdot(u[1], c23), -vdot(u[0], c23), vdot(u[3], c01), -vdot(u[0], c12))
    gram = chain(jnp.add, [x * x for x in n])
    regular = gram > 1e3 * float(jnp.finfo(dtype).eps)
    gram = jnp.where(regular, gram, 1.0)
    # (S S^T)^{-1} = adj / det by cofactors; S S^T = sum_l u_l u_l^T (rows mm[0..2]).
    mm = tuple(tuple(chain(jnp.add, [x[i] * x[j] for x in u]) for j in range(3)) for i in range(3))
    minv = (vcross(mm[1], mm[2]), vcross(mm[2], mm[0]), vcross(mm[0], mm[1]))
    z0 = tuple(-p.mass * vdot(row, p.gravity) / gram for row in minv)
    z1 = tuple(p.mass * vdot(row, p.d) / gram for row in minv)
    t0 = [vdot(x, z0) for x in u]
    t1 = [vdot(x, z1) for x in u]

    # Per cable, rows  n_l lambda + (a0 + a1 a) >= 0  (A: tau_l above its lower bounds) and
    # -n_l lambda + (b0 + b1 a) >= 0  (B: tau_l below its upper bounds), sorted by the sign of
    # n_l into lower (low) and upper (up) bounds on lambda; own rows: the cable's box.
    low, up, own = [], [], []
    for l in range(4):
        a_rows = [(t0[l] - p.tau_min[l], t1[l])]
        b_rows = [(p.tau_max[l] - t0[l], -t1[l])]
        own.append((p.tau_max[l] - p.tau_min[l], jnp.zeros_like(t1[l])))
        if actuator_flag(actuator) is not False:
            big_p, big_q, q = _torque_bounds(p, l)
            # (Traced ``actuator``: where it is False, copies of the tension rows.)
            a_rows.append(pick_actuator(actuator, (t0[l] - big_p, t1[l] - q), a_rows[0]))
            b_rows.append(pick_actuator(actuator, (big_q - t0[l], q - t1[l]), b_rows[0]))
            # Written directly: left as combinations the t_l terms would cancel only to
            # rounding (FMA contraction), and that corrupted reverse-mode gradients under jit.
            own_torque = [
                (big_q - big_p, jnp.zeros_like(q)),
                (big_q - p.tau_min[l], q),
                (p.tau_max[l] - big_p, -q),
            ]
            box = own[-1]
            own += [pick_actuator(actuator, x, box) for x in own_torque]
        pos = n[l] >= 0
        pick = jax.tree_util.tree_map
        low.append(pick(lambda x, y, pos=pos: jnp.where(pos, x, y), a_rows, b_rows))
        up.append(pick(lambda x, y, pos=pos: jnp.where(pos, y, x), a_rows, b_rows))
    an = [jnp.abs(x) for x in n]
    # Eliminating lambda: |n_l'| f_low(l) + |n_l| f_up(l') >= 0 for all l != l' (a cable with
    # n_l = 0 thus gets f >= 0 through its partners).
    rows = [
        (an[j] * f[0] + an[i] * g[0], an[j] * f[1] + an[i] * g[1])
        for i, j in itertools.permutations(range(4), 2)
        for f in low[i]
        for g in up[j]
    ]
    rows += own
    c0, c1 = [x[0] for x in rows], [x[1] for x in rows]
    # Bounds on |c0| and |c1| (rounding levels in interval_from_rows).
    big = chain(jnp.maximum, an)
    s0 = 2 * big * chain(jnp.maximum, [jnp.abs(f[0]) for rs in low + up for f in rs])
    s1 = 2 * big * chain(jnp.maximum, [jnp.abs(f[1]) for rs in low + up for f in rs])
    s0 = jnp.maximum(s0, chain(jnp.maximum, [jnp.abs(x[0]) for x in own]))
    s1 = jnp.maximum(s1, chain(jnp.maximum, [jnp.abs(x[1]) for x in own]))
    lower, upper, ok = interval_from_rows(c0, c1, (s0, s1))
    return _finish(lower, upper, ok & regular & p.valid)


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


def limits_zonotope(p: LineProblem, actuator) -> tuple[jax.Array, jax.Array, jax.Array]:
    r"""Exact limits for any number ``k >= 3`` of live cables (zonotope slabs, see module);
    ``actuator``: a bool or a traced boolean (module docstring).

    Every row (slab side or ``hi_l - lo_l >= 0``) is concave in ``a`` (``hi`` is concave,
    ``lo`` convex), so its feasible set is the intersection of the half-lines of the affine
    extensions of its pieces: all pieces' rows go into one pool and a single interval
    computation gives the exact limits, with no sort and no per-segment bookkeeping.

    Returns ``(a_min, a_max, feasible)`` with NaN limits where infeasible. Poses where the live
    cables do not span R^3 are infeasible.
    """
    p = stacked(p)  # the general solver works on arrays
    u = p.u
    k = u.shape[0]
    dtype = u.dtype
    ii, jj = _pairs(k)
    normals = cross3(u[ii], u[jj])  # (P, 3), P = k (k - 1) / 2
    sigma = dot3(normals[:, None, :], u[None, :, :])  # (P, k)
    abs_sigma = jnp.abs(sigma)
    spans = reduce_last(jnp.maximum, abs_sigma.reshape(-1)) > 1e3 * float(jnp.finfo(dtype).eps)
    np0 = -p.mass * dot3(normals, p.gravity)  # n . p(a) = np0 + np1 a,  p(a) = m (a d - g)
    np1 = p.mass * dot3(normals, p.d)

    lo0, hi0 = p.tau_min[None, :], p.tau_max[None, :]
    lo1 = hi1 = jnp.zeros_like(lo0)
    if actuator_flag(actuator) is not False:
        pieces = _pieces(p)
        # (Traced ``actuator``: where it is False, the tension box on every piece.)
        off = tuple(jnp.broadcast_to(x, pieces[0].shape) for x in (lo0, lo1, hi0, hi1))
        lo0, lo1, hi0, hi1 = pick_actuator(actuator, pieces, off)

    # Both sides of the slab normal to n: with the box's centre c_l = (lo_l + hi_l) / 2 and
    # half-width h_l = (hi_l - lo_l) / 2, sum_l max(sigma lo, sigma hi) - n . p = H + M and
    # n . p - sum_l min(sigma lo, sigma hi) = H - M, where H = sum_l |sigma_l| h_l and
    # M = sum_l sigma_l c_l - n . p: one product per normal and cable for both sides (the
    # sums as (G, k) x (k, P) products: 2x faster under vmap than one row per side).
    def per_normal(x, s):
        return jnp.einsum("gl,pl->gp", x, s)

    h0, h1 = 0.5 * (hi0 - lo0), 0.5 * (hi1 - lo1)
    big_h0, big_h1 = per_normal(h0, abs_sigma), per_normal(h1, abs_sigma)
    big_m0 = per_normal(0.5 * (hi0 + lo0), sigma) - np0[None, :]
    big_m1 = per_normal(0.5 * (hi1 + lo1), sigma) - np1[None, :]
    c0 = [(big_h0 + big_m0).reshape(-1), (big_h0 - big_m0).reshape(-1), (hi0 - lo0).reshape(-1)]
    c1 = [(big_h1 + big_m1).reshape(-1), (big_h1 - big_m1).reshape(-1), (hi1 - lo1).reshape(-1)]
    lower, upper, ok = interval_from_rows(c0, c1)
    return _finish(lower, upper, ok & spans & p.valid)
