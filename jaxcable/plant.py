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
positive definite, so the solution is unique; we find it exactly by trying every taut set
(``2^m`` of them, a fixed-shape computation) and keeping the one that satisfies the conditions.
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

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable._small import solve3 as _solve3
from jaxcable.kinematics import structure_matrix
from jaxcable.robot import CableRobot

__all__ = ["PlantState", "plant_tensions", "plant_derivatives", "plant_step", "rest_state",
           "SLACK_TOL"]  # fmt: skip

#: A cable whose geometric length is shorter than its paid-out length by more than this [m] is
#: slack whatever the dynamics say (the Baumgarte term only acts on taut cables).
SLACK_TOL = 1e-4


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
    vec = robot.anchors - r[None, :]
    length = jnp.sqrt(jnp.sum(vec * vec, axis=1))
    u = vec / length[:, None]
    l0 = length if l0 is None else jnp.asarray(l0)
    theta = (length - l0) / robot.rho
    omega = -(u @ v) / robot.rho  # eq. 12
    return PlantState(r=r, v=v, theta=theta, omega=omega), l0


def _subsets(m: int) -> np.ndarray:
    """All ``2^m`` taut sets as a ``(2^m, m)`` 0/1 array (fixed, static)."""
    return np.array(list(itertools.product((0.0, 1.0), repeat=m)))


def plant_tensions(
    robot: CableRobot,
    state: PlantState,
    c: jax.Array,
    l0: jax.Array,
    alive: jax.Array,
    stab_omega: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    r"""Cable tensions (m,) [N] and the taut mask (m,) from the LCP of the module docstring.

    ``alive`` (m,) is 1 for intact cables, 0 for broken ones (never taut)."""
    r, v = state.r, state.v
    vec = robot.anchors - r[None, :]
    length = jnp.sqrt(jnp.sum(vec * vec, axis=1))
    u = vec / length[:, None]
    ldot_geo = -(u @ v)
    vperp2 = jnp.sum(v * v) - ldot_geo**2  # |(I - u u^T) v|^2
    gap = length - l0 - robot.rho * state.theta
    gap_rate = ldot_geo - robot.rho * state.omega
    beta = -2.0 * stab_omega * gap_rate - stab_omega**2 * gap
    # g'' = -u.(S tau/m + g) + |v_perp|^2/l - rho (c - b omega + rho tau)/jm = q - A tau
    q = -(u @ robot.gravity) + vperp2 / length
    q = q - robot.rho * (c - robot.b * state.omega) / robot.jm
    b = q - beta
    dinv = robot.jm / robot.rho**2  # diag(A - S^T S/m)^-1
    candidate = alive * (gap > -SLACK_TOL)

    sets = jnp.asarray(_subsets(robot.n_cables), r.dtype) * candidate[None, :]  # (K, m)
    # Woodbury: (D_T + S_T^T S_T/m)^-1
    #   = D_T^-1 - D_T^-1 S_T^T (m I + S_T D_T^-1 S_T^T)^-1 S_T D_T^-1
    w = sets * (dinv * b)[None, :]  # D_T^-1 b_T, (K, m)
    mats = robot.mass * jnp.eye(3, dtype=r.dtype)[None] + jnp.einsum(
        "km,mi,mj->kij", sets * dinv[None, :], u, u
    )
    inner = _solve3(mats, w @ u)  # (K, 3)
    tau = w - sets * dinv[None, :] * (inner @ u.T)  # (K, m)
    # y = A tau - b for the cables left out (A tau = S^T S tau/m + D tau).
    y = (tau @ u) @ u.T / robot.mass + tau / dinv[None, :] - b[None, :]
    scale = 1.0 + jnp.max(jnp.abs(b))
    viol = jnp.sum(jnp.maximum(-tau, 0.0), axis=1) + jnp.sum(
        (1.0 - sets) * candidate[None, :] * jnp.maximum(-y, 0.0), axis=1
    )
    # Unique solution: its violation is at rounding level; take the smallest (ties: first).
    k = jnp.argmin(viol / scale)
    tau_k = jnp.maximum(tau[k], 0.0) * sets[k]
    return tau_k, sets[k]


def plant_derivatives(robot, state, c, l0, alive, stab_omega):
    r"""Accelerations ``(r'', theta'')`` and tensions for torques ``c`` (broken motors get zero
    torque)."""
    c = c * alive
    tau, taut = plant_tensions(robot, state, c, l0, alive, stab_omega)
    rdd = structure_matrix(robot.anchors, state.r) @ tau / robot.mass + robot.gravity
    thdd = (-robot.b * state.omega + c + robot.rho * tau) / robot.jm
    return rdd, thdd, tau, taut


def plant_step(robot, state, c, l0, alive, stab_omega, dt):
    r"""One semi-implicit Euler step of length ``dt`` [s]; returns ``(state, tau, taut)``."""
    rdd, thdd, tau, taut = plant_derivatives(robot, state, c, l0, alive, stab_omega)
    v = state.v + dt * rdd
    omega = state.omega + dt * thdd
    new = PlantState(r=state.r + dt * v, v=v, theta=state.theta + dt * omega, omega=omega)
    return new, tau, taut
