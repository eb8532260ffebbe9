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

Motor speed and power limits: at the sample's velocity the motor speeds
``omega_l = -(u_l . v)/rho_l`` are fixed, so the speed-dependent torque bounds
(:func:`jaxcable.model.robot.speed_torque_bounds`) are constants of the sample and the torque
rows stay affine in ``a``. :func:`build_problem` puts those effective bounds in ``c_min`` and
``c_max`` (the static bounds exactly when the limits are off), so every kernel applies them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.model.robot import CableRobot, motor_speed, speed_torque_bounds
from jaxcable.model.vectors import Vec, chain, select_live, unstack3, vdot, vnorm


class LineProblem(NamedTuple):
    r"""Data of the LP for one sample, restricted to the ``k`` live cables.

    Scalar style (see :mod:`jaxcable._small`): vectors are tuples of 3 scalars and per-cable
    fields tuples of ``k`` scalars. :func:`stacked` gives the same data as arrays.
    """

    u: tuple  # k live unit vectors u_l (the live columns of S), each a Vec
    d: Vec  # unit direction
    mass: jax.Array  # ()
    gravity: Vec
    tau_min: tuple  # k scalars each, from here on
    tau_max: tuple
    rho: tuple
    e: tuple  # torque per unit acceleration along d (see module docstring)
    kappa: tuple  # velocity-dependent torque terms
    c_min: tuple  # the effective (speed-dependent) torque bounds at the sample's velocity
    c_max: tuple
    valid: jax.Array  # () bool: pose and input are usable (see build_problem)


def stacked(p: LineProblem) -> LineProblem:
    r"""The same problem with array fields: ``u (k, 3)``, ``d``/``gravity (3,)``, the
    per-cable fields ``(k,)`` (for the general solvers, which work on arrays)."""
    return p._replace(
        u=jnp.stack([jnp.stack(x) for x in p.u]),
        d=jnp.stack(p.d),
        gravity=jnp.stack(p.gravity),
        **{
            f: jnp.stack(getattr(p, f))
            for f in ("tau_min", "tau_max", "rho", "e", "kappa", "c_min", "c_max")
        },
    )


def is_mask(broken) -> bool:
    r"""Whether ``broken`` is a boolean mask ``(m,)`` of the broken cables (any number broken)
    rather than one integer index (or None)."""
    return broken is not None and jnp.ndim(broken) == 1 and jnp.asarray(broken).dtype == bool


def build_problem(
    robot: CableRobot, r: jax.Array, d: jax.Array, v: jax.Array, broken: jax.Array | None
) -> LineProblem:
    r"""Reduce eqs. 17 and 20-21 at one sample to a :class:`LineProblem`.

    ``d`` is normalised here. ``c_min``/``c_max`` are the motors' torque bounds at their
    speeds ``-(u_l . v)/rho_l`` (:func:`~jaxcable.model.robot.speed_torque_bounds`).
    ``broken``: None (intact), a 0-based index (its cable is dropped: ``k = m - 1`` live) or
    a boolean mask ``(m,)`` of the broken cables (every cable kept, the dead ones inert: see
    below). ``valid`` is False when ``d`` has zero length, when ``r`` lies on a live anchor (a
    cable of zero length has no direction), or when ``broken`` is out of range; such samples come
    back infeasible with NaN limits, never as an exception.
    """
    m = robot.n_cables
    dtype = r.dtype
    tiny = jnp.finfo(dtype).tiny ** 0.5
    rv, vv = unstack3(r), unstack3(v)
    dv = unstack3(d)
    dnorm = vnorm(dv)
    dsafe = jnp.where(dnorm > tiny, dnorm, 1.0)
    dv = tuple(x / dsafe for x in dv)
    v2 = vdot(vv, vv)

    # Select the live cables' data first (robot-level: with a scalar ``broken`` this is done
    # once per batch, not per sample), then compute only for them.
    fields = ("tau_min", "tau_max", "rho", "jm", "b", "c_min", "c_max", "omega_0", "p_max")
    per_cable = [
        (tuple(robot.anchors[i, c] for c in range(3)), {f: getattr(robot, f)[i] for f in fields})
        for i in range(m)
    ]
    masked = is_mask(broken)
    live = per_cable if masked else select_live(per_cable, broken)
    u, e, kappa, on_anchor, c_min, c_max = [], [], [], [], [], []
    for anchor, par in live:
        vec = tuple(anchor[c] - rv[c] for c in range(3))  # eq. 28
        length = vnorm(vec)
        on_anchor.append(length <= tiny)
        safe_len = jnp.where(on_anchor[-1], 1.0, length)
        ul = tuple(x / safe_len for x in vec)  # eq. 1
        k_inertia = par["jm"] / par["rho"]
        uv = vdot(ul, vv)
        # u'_l . v = -(|v|^2 - (u_l . v)^2) / l_l (eq. 13 with u' = -(I - u u^T) v / l).
        udot_v = -(v2 - uv * uv) / safe_len
        kappa.append(k_inertia * udot_v + par["b"] / par["rho"] * uv)
        e.append(k_inertia * vdot(ul, dv))
        u.append(ul)
        lo, hi = speed_torque_bounds(
            par["c_min"], par["c_max"], par["omega_0"], par["p_max"], motor_speed(par["rho"], uv)
        )
        c_min.append(lo)
        c_max.append(hi)
    tau_min, tau_max, rho = (
        tuple(par[f] for _, par in live) for f in ("tau_min", "tau_max", "rho")
    )

    if masked:
        # A mask of the broken cables (several may be broken, issue 17): every cable stays a
        # column, a dead one with the box [0, 0], no direction (u = 0: it spans nothing) and a
        # torque row that cannot bind (e = kappa = 0 within [-1, 1] N m: its motor is
        # decoupled). The LP is the same as with the dead columns dropped.
        dead = [broken[i] for i in range(m)]
        zero = jnp.zeros((), dtype)
        one = jnp.ones((), dtype)
        u = [tuple(jnp.where(dl, zero, x) for x in ul) for dl, ul in zip(dead, u, strict=True)]
        e, kappa = (
            [jnp.where(dl, zero, x) for dl, x in zip(dead, xs, strict=True)] for xs in (e, kappa)
        )
        c_min = [jnp.where(dl, -one, x) for dl, x in zip(dead, c_min, strict=True)]
        c_max = [jnp.where(dl, one, x) for dl, x in zip(dead, c_max, strict=True)]
        tau_min, tau_max = (
            tuple(jnp.where(dl, zero, x) for dl, x in zip(dead, xs, strict=True))
            for xs in (tau_min, tau_max)
        )
        on_anchor = [a & ~dl for a, dl in zip(on_anchor, dead, strict=True)]
    valid = (dnorm > tiny) & ~chain(jnp.logical_or, on_anchor)
    if broken is not None and not masked:
        valid = valid & (broken >= 0) & (broken < m)
    return LineProblem(
        u=tuple(u),
        d=dv,
        mass=robot.mass,
        gravity=unstack3(robot.gravity),
        tau_min=tau_min,
        tau_max=tau_max,
        rho=rho,
        e=tuple(e),
        kappa=tuple(kappa),
        c_min=tuple(c_min),
        c_max=tuple(c_max),
        valid=valid,
    )
