r"""The coupled dynamics of the point mass and its actuators (paper eqs. 4-6, 15, 27-28).

State (:class:`PlantState`): end-effector position ``r`` and velocity ``v`` (3,), motor angles
``theta`` and speeds ``omega`` (m,). Input: motor torques ``c`` (m,). Each cable is
inextensible: it is *taut* when its geometric length ``|a_i - r|`` equals its paid-out length
``l0_i + rho_i theta_i`` (eq. 6), and *slack* (zero tension) when shorter.

Equations, for the tensions ``tau`` (m,):

.. math::
    m \ddot r = S \tau + m g \quad (15), \qquad
    j_m \ddot\theta = -b \dot\theta + c + \rho \tau \quad (5),

and for a taut cable the gap ``g_i = |a_i - r| - l0_i - rho_i theta_i`` has
``g''_i = beta_i = -2 zeta w g'_i - w^2 g_i`` (Baumgarte stabilisation of the holonomic
constraint, which keeps the fixed-step integration on the constraint; ``w`` is
``stab_omega``). Eliminating the accelerations gives ``g'' = q - A tau`` with the positive
definite ``A = S^T S / m + diag(rho^2 / j_m)``, so the tensions solve the linear
complementarity problem

.. math::
    \tau \ge 0,\quad y = A\tau - (q - \beta) \ge 0,\quad \tau^T y = 0

(a cable pulls only while it would otherwise stretch; one that would go slack does). ``A`` is
positive definite, so the solution is unique. For a taut set ``T`` the tensions solve the
linear system of the taut rows (Woodbury: one 3 x 3 solve), and ``T`` is the solution when the
sign conditions hold (``tau_T >= 0``, ``y >= 0`` for the others). Two exact solvers:

* :func:`plant_tensions`: tries every taut set (``2^m`` of them, a fixed-shape computation) and
  keeps the one that satisfies the conditions;
* :func:`plant_tensions_warm`: solves for the previous step's taut set only and checks the
  conditions (``ok``); the rollout falls back to :func:`plant_tensions` for the samples where
  the check fails (the set changed), so the result is the same exact solution at a sixteenth
  of the cost on the steps where nothing changes, which is nearly all of them.

Cables already slack by more than ``SLACK_TOL`` and broken cables are never taut. A broken
cable's motor is decoupled: zero tension and zero torque.

Deviation from eq. 25 (notes): the paper writes an end-effector friction ``-(b/m) v``; the
physical friction is the motors' (eq. 4) and reaches the end effector through the taut cables,
which is what this model does. There is no friction term on the end effector itself.

Integrator: semi-implicit (symplectic) Euler with a fixed step ``dt`` (the rollout uses
``substeps`` plant steps per control period); the tests compare it with a 4x finer step.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.model.kinematics import unit_vectors
from jaxcable.model.robot import CableRobot
from jaxcable.model.vectors import matvec, mdot, rmax, rsum, vecmat, weighted_gram
from jaxcable.model.vectors import solve3 as _solve3

__all__ = [
    "PlantState",
    "plant_tensions",
    "plant_tensions_warm",
    "plant_tensions_exact",
    "plant_derivatives",
    "plant_accelerations",
    "plant_integrate",
    "plant_step",
    "rest_state",
    "SLACK_TOL",
    "WARM_TOL",
]

#: A cable whose geometric length is shorter than its paid-out length by more than this [m] is
#: slack whatever the dynamics say (the Baumgarte term only acts on taut cables).
SLACK_TOL = 1e-4
#: A taut set is the LCP's solution when its sign violation, relative to ``1 + max |b|``, is at
#: most this: rounding of the 3 x 3 solve is ~1e-15, and the solution is unique and continuous,
#: so a set accepted at this level differs from the enumeration's pick only at rounding level.
WARM_TOL = 1e-12


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlantState:
    r"""``r``, ``v`` (3,) [m, m/s]; ``theta``, ``omega`` (m,) motor angles [rad] and speeds
    [rad/s]. The zero angle is where the paid-out length is ``l0`` (the calibration)."""

    r: jax.Array
    v: jax.Array
    theta: jax.Array
    omega: jax.Array


def rest_state(robot: CableRobot, r, v, l0=None) -> tuple[PlantState, jax.Array]:
    r"""A state with every cable taut at ``r`` moving at ``v``; returns ``(state, l0)`` with
    ``l0`` the calibration lengths (``theta = 0`` at ``r`` unless ``l0`` is given)."""
    r = jnp.asarray(r)
    v = jnp.asarray(v)
    u, length = unit_vectors(robot.anchors, r)
    l0 = length if l0 is None else jnp.asarray(l0)
    theta = (length - l0) / robot.rho
    omega = -matvec(u, v) / robot.rho  # eq. 12
    return PlantState(r=r, v=v, theta=theta, omega=omega), l0


def _subsets(m: int) -> np.ndarray:
    """All ``2^m`` taut sets as a ``(2^m, m)`` 0/1 array (fixed, static)."""
    return np.array(list(itertools.product((0.0, 1.0), repeat=m)))


class _Lcp(NamedTuple):
    u: jax.Array  # (m, 3) unit vectors towards the anchors
    b: jax.Array  # (m,) q - beta: the gap acceleration without tensions, minus Baumgarte
    dinv: jax.Array  # (m,) jm / rho^2 = diag(A - S^T S / m)^-1
    candidate: jax.Array  # (m,) 1 where the cable may be taut (alive, not slack)
    scale: jax.Array  # () 1 + max |b|: the scale of the sign conditions
    mass: jax.Array


def _lcp(robot, state, c, l0, alive, stab_omega) -> _Lcp:
    r, v = state.r, state.v
    u, length = unit_vectors(robot.anchors, r)
    ldot_geo = -matvec(u, v)
    vperp2 = mdot(v, v) - ldot_geo**2  # |(I - u u^T) v|^2
    gap = length - l0 - robot.rho * state.theta
    gap_rate = ldot_geo - robot.rho * state.omega
    beta = -2.0 * stab_omega * gap_rate - stab_omega**2 * gap
    # g'' = -u.(S tau/m + g) + |v_perp|^2/l - rho (c - b omega + rho tau)/jm = q - A tau
    q = -matvec(u, robot.gravity) + vperp2 / length
    q = q - robot.rho * (c - robot.b * state.omega) / robot.jm
    b = q - beta
    return _Lcp(
        u=u,
        b=b,
        dinv=robot.jm / robot.rho**2,
        candidate=alive * (gap > -SLACK_TOL),
        scale=1.0 + rmax(jnp.abs(b)),
        mass=robot.mass,
    )


def _solve_set(p: _Lcp, taut: jax.Array) -> tuple[jax.Array, jax.Array]:
    r"""Tensions ``tau`` (m,) with the rows of the taut set ``taut`` (0/1) solved exactly and the
    others at zero, and the gap accelerations' slack ``y = A tau - b`` (m,).

    Woodbury: ``(D_T + S_T^T S_T/m)^-1 = D_T^-1 - D_T^-1 S_T^T (m I + S_T D_T^-1 S_T^T)^-1 S_T
    D_T^-1`` (one 3 x 3 solve, by the adjugate)."""
    w = taut * p.dinv
    mat = p.mass * jnp.eye(3, dtype=p.u.dtype) + weighted_gram(w, p.u)
    inner = _solve3(mat, vecmat(w * p.b, p.u))
    tau = w * (p.b - matvec(p.u, inner))
    y = matvec(p.u, vecmat(tau, p.u)) / p.mass + tau / p.dinv - p.b
    return tau, y


def _violation(p: _Lcp, taut, tau, y) -> jax.Array:
    """Relative violation of the sign conditions (0 for the LCP's solution, to rounding)."""
    viol = rsum(jnp.maximum(-tau, 0.0)) + rsum((1.0 - taut) * p.candidate * jnp.maximum(-y, 0.0))
    return viol / p.scale


def plant_tensions(
    robot: CableRobot,
    state: PlantState,
    c: jax.Array,
    l0: jax.Array,
    alive: jax.Array,
    stab_omega: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    r"""Cable tensions (m,) [N] and the taut mask (m,) from the LCP of the module docstring,
    by enumerating every taut set (exact; the reference for :func:`plant_tensions_warm`).

    ``alive`` (m,) is 1 for intact cables, 0 for broken ones (never taut)."""
    tau, taut, _ = _enumerate(_lcp(robot, state, c, l0, alive, stab_omega))
    return tau, taut


def _enumerate(p: _Lcp):
    sets = jnp.asarray(_subsets(p.u.shape[0]), p.u.dtype) * p.candidate[None, :]  # (K, m)
    tau, y = jax.vmap(lambda s: _solve_set(p, s))(sets)
    viol = jax.vmap(lambda s, t, y_: _violation(p, s, t, y_))(sets, tau, y)
    # Unique solution: its violation is at rounding level; take the smallest (ties: first).
    k = jnp.argmin(viol)
    return jnp.maximum(tau[k], 0.0) * sets[k], sets[k], viol[k]


def plant_tensions_warm(robot, state, c, l0, alive, stab_omega, taut_prev):
    r"""The LCP's tensions for the taut set of the previous step (``taut_prev`` (m,), 0/1,
    restricted to the cables that may pull now), and whether that set is the solution.

    Returns ``(tau, taut, ok, residual)``: where ``ok`` is False the set changed and the caller
    must use :func:`plant_tensions` (the rollout does, for those samples only); ``residual``
    is the relative sign violation of the returned solution."""
    p = _lcp(robot, state, c, l0, alive, stab_omega)
    taut = taut_prev * p.candidate
    tau, y = _solve_set(p, taut)
    res = _violation(p, taut, tau, y)
    return jnp.maximum(tau, 0.0) * taut, taut, res <= WARM_TOL, res


def plant_tensions_exact(robot, state, c, l0, alive, stab_omega):
    r""":func:`plant_tensions` with the relative residual of its solution:
    ``(tau, taut, residual)``."""
    return _enumerate(_lcp(robot, state, c, l0, alive, stab_omega))


def plant_accelerations(robot, state, c, tau):
    r"""Accelerations ``(r'', theta'')`` for torques ``c`` (zero for broken motors) and
    tensions ``tau`` (eqs. 5, 15)."""
    u, _ = unit_vectors(robot.anchors, state.r)
    rdd = vecmat(tau, u) / robot.mass + robot.gravity
    thdd = (-robot.b * state.omega + c + robot.rho * tau) / robot.jm
    return rdd, thdd


def plant_integrate(state: PlantState, rdd, thdd, dt) -> PlantState:
    """One semi-implicit (symplectic) Euler step of length ``dt`` [s]."""
    v = state.v + dt * rdd
    omega = state.omega + dt * thdd
    return PlantState(r=state.r + dt * v, v=v, theta=state.theta + dt * omega, omega=omega)


def plant_derivatives(robot, state, c, l0, alive, stab_omega):
    r"""Accelerations ``(r'', theta'')`` and tensions for torques ``c`` (broken motors get zero
    torque)."""
    c = c * alive
    tau, taut = plant_tensions(robot, state, c, l0, alive, stab_omega)
    rdd, thdd = plant_accelerations(robot, state, c, tau)
    return rdd, thdd, tau, taut


def plant_step(robot, state, c, l0, alive, stab_omega, dt):
    r"""One semi-implicit Euler step of length ``dt`` [s]; returns ``(state, tau, taut)``."""
    rdd, thdd, tau, taut = plant_derivatives(robot, state, c, l0, alive, stab_omega)
    return plant_integrate(state, rdd, thdd, dt), tau, taut
