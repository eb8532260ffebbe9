r"""Kinematics of the point-mass cable robot (paper eqs. 1-3, 6-7, 12-17, 28).

Single-sample functions: ``r``, ``v``, ``rdd`` have shape ``(3,)``; batch them with
``jax.vmap``. Sign conventions (``shared/PAPER-NOTES.md``):

* ``u_i`` is the unit vector from the end effector to anchor ``i`` (eq. 1),
* ``l'_i = -u_i . v`` and ``l''_i = -u_i . r'' - u'_i . v`` with
  ``u'_i = -(I - u_i u_i^T) v / l_i`` (eqs. 12-13),
* motor torque ``c_i = (j_m/rho) l''_i + (b/rho) l'_i - rho tau_i`` (eq. 7): a pulling motor has
  negative torque.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcable.model.robot import CableRobot
from jaxcable.model.vectors import norm3, solve3, vecmat, weighted_gram

__all__ = [
    "cable_vectors",
    "cable_lengths",
    "structure_matrix",
    "unit_vectors",
    "wrench_matrix",
    "length_rates",
    "structure_matrix_rate",
    "length_accelerations",
    "motor_torques",
    "torque_map",
    "lengths_from_angles",
    "angles_from_lengths",
    "direct_kinematics",
]


def cable_vectors(anchors: jax.Array, r: jax.Array) -> jax.Array:
    r"""Cable vectors ``l_i = a_i - r`` (eq. 28). Returns ``(m, 3)`` [m]."""
    return anchors - r[None, :]


def cable_lengths(anchors: jax.Array, r: jax.Array) -> jax.Array:
    r"""Cable lengths ``|a_i - r|``, ``(m,)`` [m]. Gradient is finite (zero) on an anchor."""
    return norm3(cable_vectors(anchors, r))


def structure_matrix(anchors: jax.Array, r: jax.Array) -> jax.Array:
    r"""Structure matrix ``S = [u_1 ... u_m]`` (eq. 1), shape ``(3, m)``.

    Column ``i`` is the unit vector from ``r`` towards anchor ``i``. On an anchor the column is
    zero (and the caller flags the pose; see :mod:`jaxcable.limits`).
    """
    vec = cable_vectors(anchors, r)
    length = norm3(vec)
    safe = jnp.where(length > 0, length, 1.0)
    return (vec / safe[:, None]).T


def unit_vectors(anchors: jax.Array, r: jax.Array) -> tuple[jax.Array, jax.Array]:
    r"""The columns of ``S`` as rows, ``u (m, 3)``, and the cable lengths ``(m,)`` (the
    transpose-free form of :func:`structure_matrix` for kernels: zero rows on an anchor)."""
    vec = cable_vectors(anchors, r)
    length = norm3(vec)
    safe = jnp.where(length > 0, length, 1.0)
    return vec / safe[:, None], length


def wrench_matrix(robot: CableRobot, r: jax.Array) -> jax.Array:
    r"""``W = [S  m g]`` of eq. 3, shape ``(3, m + 1)``: ``W [tau; 1]`` is the total force."""
    s = structure_matrix(robot.anchors, r)
    return jnp.concatenate([s, (robot.mass * robot.gravity)[:, None]], axis=1)


def length_rates(anchors: jax.Array, r: jax.Array, v: jax.Array) -> jax.Array:
    r"""Cable length rates ``l' = -S^T v`` (eq. 12 times rho), ``(m,)`` [m/s]."""
    return -structure_matrix(anchors, r).T @ v


def structure_matrix_rate(anchors: jax.Array, r: jax.Array, v: jax.Array) -> jax.Array:
    r"""Time derivative of ``S``: columns ``u'_i = -(I - u_i u_i^T) v / l_i``, ``(3, m)``."""
    vec = cable_vectors(anchors, r)
    length = norm3(vec)
    safe = jnp.where(length > 0, length, 1.0)
    u = vec / safe[:, None]
    udot = -(v[None, :] - (u @ v)[:, None] * u) / safe[:, None]
    return udot.T


def length_accelerations(
    anchors: jax.Array, r: jax.Array, v: jax.Array, rdd: jax.Array
) -> jax.Array:
    r"""Cable length accelerations ``l'' = -S^T r'' - S'^T v`` (eq. 13 times rho), ``(m,)``."""
    s = structure_matrix(anchors, r)
    sdot = structure_matrix_rate(anchors, r, v)
    return -s.T @ rdd - sdot.T @ v


def motor_torques(
    robot: CableRobot, r: jax.Array, v: jax.Array, rdd: jax.Array, tau: jax.Array
) -> jax.Array:
    r"""Motor torques of eq. 7, ``c = (j_m/rho) l'' + (b/rho) l' - rho tau``, ``(m,)`` [N m].

    Args:
        r, v, rdd: end-effector position [m], velocity [m/s], acceleration [m/s^2], ``(3,)``.
        tau: cable tensions ``(m,)`` [N].
    """
    ldd = length_accelerations(robot.anchors, r, v, rdd)
    ld = length_rates(robot.anchors, r, v)
    return robot.jm / robot.rho * ldd + robot.b / robot.rho * ld - robot.rho * tau


def torque_map(robot: CableRobot, r: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
    r"""Eq. 17 as an affine map of the tensions: ``c = c0 + C tau``.

    With ``r'' = (S tau + G)/m`` (eq. 15, G = m g) substituted in eq. 7,

    .. math::
        c = -\tfrac{b}{\rho} S^T v - \tfrac{j_m}{\rho} \dot S^T v
            + \left(-\rho I - \tfrac{j_m}{m\rho} S^T S\right)\tau - \tfrac{j_m}{m\rho} S^T G.

    (The notes: eq. 21 writes ``G`` where eq. 17 has ``S'^T v``; eq. 17 is right.)
    Per-cable ``rho``, ``j_m``, ``b`` multiply row-wise. Returns ``c0 (m,)`` and ``C (m, m)``.
    """
    s = structure_matrix(robot.anchors, r)
    sdot = structure_matrix_rate(robot.anchors, r, v)
    k = robot.jm / robot.rho
    c0 = -robot.b / robot.rho * (s.T @ v) - k * (sdot.T @ v) - k * (s.T @ robot.gravity)
    big_c = -jnp.diag(robot.rho) - (k / robot.mass)[:, None] * (s.T @ s)
    return c0, big_c


def lengths_from_angles(l0: jax.Array, rho: jax.Array, theta: jax.Array) -> jax.Array:
    r"""Cable lengths from motor angles, ``l = l0 + rho theta`` (eq. 6)."""
    return l0 + rho * theta


def angles_from_lengths(l0: jax.Array, rho: jax.Array, lengths: jax.Array) -> jax.Array:
    r"""Motor angles from cable lengths, the inverse of eq. 6."""
    return (lengths - l0) / rho


def direct_kinematics(
    anchors: jax.Array,
    lengths: jax.Array,
    taut: jax.Array | None = None,
    *,
    gravity: jax.Array | None = None,
    r0: jax.Array | None = None,
    iterations: int = 30,
) -> jax.Array:
    r"""Position from cable lengths (forward kinematics), for any set of >= 3 taut cables.

    Minimises ``sum_i w_i (|a_i - r| - l_i)^2`` over the cables with ``w_i = 1`` (``taut``)
    with a fixed number of damped Gauss-Newton (Levenberg-Marquardt) steps, so the function is
    jittable, vmappable and differentiable (through the unrolled iterations).

    Solution choice: suspended robots whose taut anchors are coplanar have two mirror solutions;
    the start point lies below the anchors (along ``gravity``), so the iteration converges to the
    one below. The default start is the centroid of the taut anchors moved along gravity by the
    mean cable length over sqrt(2), which sits inside the basin of the lower solution for the
    poses a suspended robot reaches. Pass ``r0`` (for example the last estimate in a control loop)
    for the fastest convergence.

    Args:
        anchors: ``(m, 3)`` [m].
        lengths: ``(m,)`` measured cable lengths [m] (e.g. :func:`lengths_from_angles`).
        taut: ``(m,)`` boolean or 0/1 weights; default all cables.
        gravity: ``(3,)`` gravity vector used to pick "below"; default ``(0, 0, -1)``.
        r0: ``(3,)`` start point.
        iterations: number of LM steps (static).

    Returns:
        ``(3,)`` position [m]. Fewer than 3 taut cables leave ``r`` undetermined (result is the
        least-squares point the damping selects).
    """
    m = anchors.shape[0]
    dtype = anchors.dtype
    w = jnp.ones((m,), dtype) if taut is None else jnp.asarray(taut).astype(dtype)
    down = jnp.array([0.0, 0.0, -1.0], dtype) if gravity is None else gravity
    down = down / norm3(down)
    if r0 is None:
        wsum = jnp.maximum(jnp.sum(w), 1.0)
        centre = jnp.sum(w[:, None] * anchors, axis=0) / wsum
        r0 = centre + down * (jnp.sum(w * lengths) / wsum / jnp.sqrt(2.0))

    def step(r, _):
        vec = anchors - r[None, :]
        dist = norm3(vec)
        safe = jnp.where(dist > 0, dist, 1.0)
        res = w * (dist - lengths)
        jac = -w[:, None] * vec / safe[:, None]  # d|a_i - r|/dr
        jtj = weighted_gram(jnp.ones_like(w), jac)
        # Marquardt damping scaled to the problem: keeps steps bounded where J is rank-deficient.
        lam = 1e-9 * (jtj[0, 0] + jtj[1, 1] + jtj[2, 2] + 1.0)
        # Small products unrolled and a 3 x 3 solve by the adjugate: elementwise, so a batch of
        # them fuses (jnp.linalg and @ call a kernel per tiny matrix on XLA:CPU).
        delta = solve3(jtj + lam * jnp.eye(3, dtype=dtype), -vecmat(res, jac))
        return r + delta, None

    # Fixed iteration count (no while loop): reverse-differentiable, predictable cost in a
    # control loop. A few iterations are unrolled (they fuse with the caller's step).
    if iterations <= 4:
        r = r0
        for _ in range(iterations):
            r, _ = step(r, None)
        return r
    r, _ = jax.lax.scan(step, r0, None, length=iterations)
    return r
