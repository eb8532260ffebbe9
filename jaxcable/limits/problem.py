r"""The acceleration-limit LP of eqs. 20-22 for one sample, reduced to per-cable rows.

For an end effector at ``r`` with velocity ``v`` and a unit direction ``d``, the LP in
``(tau, a)`` over the ``k`` live cables is

.. math::
    \max / \min\; a \quad\text{s.t.}\quad S\tau + m g = m a d,\qquad
    \tau_{\min} \le \tau \le \tau_{\max},\qquad
    c_{\min} \le c(\tau, a) \le c_{\max}\ \text{(with actuator dynamics)},

where ``S`` (3 x k) holds the live columns of eq. 1 and the broken cable is dropped (zero
tension, motor decoupled, no torque row; ``shared/PAPER-NOTES.md``). The torque of live cable
``l`` (eq. 7 with ``r'' = a d``, the same as eq. 17) is separable:

.. math::
    c_l = -\rho_l \tau_l - e_l a - \kappa_l,\qquad
    e_l = \tfrac{j_{m,l}}{\rho_l} u_l\!\cdot d,\qquad
    \kappa_l = \tfrac{j_{m,l}}{\rho_l} \dot u_l\!\cdot v + \tfrac{b_l}{\rho_l} u_l\!\cdot v.

So for a fixed ``a`` every tension lives in its own interval
``[lo_l(a), hi_l(a)]`` with ``lo_l(a) = max(tau_min, P_l + q_l a)``,
``hi_l(a) = min(tau_max, Q_l + q_l a)``, ``P_l = (-c_max - kappa_l)/rho_l``,
``Q_l = (-c_min - kappa_l)/rho_l``, ``q_l = -e_l/rho_l``. This is what makes the exact
solvers of :mod:`jaxcable.limits.exact` possible.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable._small import dot3, norm3, reduce_last, select_live
from jaxcable.kinematics import cable_vectors
from jaxcable.robot import CableRobot


class LineProblem(NamedTuple):
    r"""Data of the LP for one sample, restricted to the ``k`` live cables."""

    u: jax.Array  # (k, 3) live unit vectors u_l (the live columns of S, as rows)
    d: jax.Array  # (3,) unit direction
    mass: jax.Array  # ()
    gravity: jax.Array  # (3,)
    tau_min: jax.Array  # (k,)
    tau_max: jax.Array  # (k,)
    rho: jax.Array  # (k,)
    e: jax.Array  # (k,) torque per unit acceleration along d, divided as above
    kappa: jax.Array  # (k,) velocity-dependent torque terms
    c_min: jax.Array  # (k,)
    c_max: jax.Array  # (k,)
    valid: jax.Array  # () bool: pose and input are usable (see build_problem)


def build_problem(
    robot: CableRobot, r: jax.Array, d: jax.Array, v: jax.Array, broken: jax.Array | None
) -> LineProblem:
    r"""Reduce eqs. 17 and 20-21 at one sample to a :class:`LineProblem`.

    ``d`` is normalised here. ``valid`` is False when ``d`` has zero length, when ``r`` lies on
    a live anchor (a cable of zero length has no direction), or when ``broken`` is out of range;
    such samples come back infeasible with NaN limits, never as an exception.
    """
    m = robot.n_cables
    vec = select_live(cable_vectors(robot.anchors, r), broken)
    length = norm3(vec)
    dtype = vec.dtype
    tiny = jnp.finfo(dtype).tiny ** 0.5
    on_anchor = length <= tiny
    safe_len = jnp.where(on_anchor, 1.0, length)
    u = vec / safe_len[:, None]
    dnorm = norm3(d)
    valid = (dnorm > tiny) & ~reduce_last(jnp.logical_or, on_anchor)
    if broken is not None:
        valid = valid & (broken >= 0) & (broken < m)
    d = d / jnp.where(dnorm > tiny, dnorm, 1.0)

    live = partial(select_live, broken=broken)
    rho = live(robot.rho)
    k_inertia = live(robot.jm) / rho
    ud = dot3(u, d)
    uv = dot3(u, v)
    # u'_l . v = -(|v|^2 - (u_l . v)^2) / l_l (eq. 13 with u' = -(I - u u^T) v / l).
    udot_v = -(dot3(v, v) - uv * uv) / safe_len
    kappa = k_inertia * udot_v + live(robot.b) / rho * uv
    return LineProblem(
        u=u,
        d=d,
        mass=robot.mass,
        gravity=robot.gravity,
        tau_min=live(robot.tau_min),
        tau_max=live(robot.tau_max),
        rho=rho,
        e=k_inertia * ud,
        kappa=kappa,
        c_min=live(robot.c_min),
        c_max=live(robot.c_max),
        valid=valid,
    )
