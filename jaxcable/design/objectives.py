r"""Objectives with meaningful gradients: the smooth recovery cost over a batch of failure
states, the exact braking-margin objective of the limit kernels, and the design costs.

**The smooth recovery cost.** The rollout accumulates, per failure state, four integrals over
the time after the failure (``recovery.Summary``, 1 ms control steps):

.. math::
    J_r = \int |r - r_{SP}|^2 dt,\quad
    J_c = \int \sum_{live} (c^{dem}_i - \mathrm{clip}(c^{dem}_i))^2 dt,\quad
    J_s = \int |w - S\tau^{cmd}|^2 dt,\quad
    J_\ell = \int \sum_{live} (\tau_{min} - \tau_i)_+^2 dt

(tracking, torque demand beyond ``[c_min, c_max]``, tension shortfall of the clipped tensions,
lost tautness of live cables in the plant). A state's cost is their weighted sum
(:class:`CostWeights`), optionally compressed above a size ``R`` as ``R log(1 + J/R)`` (so
that a state no design recovers does not own the objective); over the batch, the mean plus
``tail_weight`` times the CVaR at ``tail_level`` (the mean of the worst ``1 - tail_level``
share, by a sort: piecewise linear in the states' costs, differentiable almost everywhere).

*Why not the recovery time?* It is a first-passage time at a control step, a step function
of every parameter: its derivative is 0 almost everywhere. The integrals are continuous in the
parameters where the events (phase switches at control steps, replans, active-set changes) do
not change, and their derivatives are those of the piecewise-smooth path. No temperature is
used: where an event changes, the cost jumps by a step's worth; tuning results are verified by
full, unsmoothed rollouts (held-out studies), never by this cost.

**The clean-share surrogate** (:func:`soft_clean`): the verdict itself, smoothed where it
can be. A recovery is clean when it reached the SP, without a connecting-path timeout, a failed
connecting-path step or a step with no admissible acceleration, and without a limit violated
by the torque, shortfall or plant-tension criteria; the rollout records the last as one signed
number, ``limit_excess`` (the largest excess over its tolerance of any of those limits, as a
share of the limit's range, over the strategy: positive exactly where one is violated,
:mod:`jaxcable.recovery.metrics`). The surrogate keeps the discrete conditions as they are
(a gate, no derivative) and replaces the step ``limit_excess <= 0`` by a logistic:

.. math::
    p_s = g_s\,\sigma(-e_s / T),\qquad \mathrm{share} = \mathrm{mean}_s\, p_s

with ``T`` the temperature (a share of the limits' ranges; default 0.01, the tolerance
itself). As ``T -> 0``, ``p_s`` is the clean flag (tested). ``e_s`` is a maximum over the
steps, continuous in the design where the rollout's events do not change. Over 43 safe
poses of cable 3 (512 states each) its rank correlation with the held-out clean share is
0.99, against 0.95 for the smooth recovery cost (docs/design.md).

**The braking margin** (:func:`braking_margin`): the exact ``a_min`` along the straight lines
from failure states to their safe pose, at the state's speed along the line, aggregated by a
soft maximum (``T log mean exp(a_min / T)``, between the mean and the maximum, within
``T log n`` of the maximum): the weakest braking on the way. Cheap (limit kernels only).

**Design costs.** :func:`sp_tension_margin`: with one cable broken the three live cables'
static tensions at the SP are unique, ``tau = -S^{-1} m g`` (eq. 3), and the SP lies in the
residual static equilibrium workspace iff they are within their bounds: the margin
``min_i min(tau_i - tau_min, tau_max - tau_i)`` [N] is exact, continuous and finite outside the
workspace too (a useful gradient back into it). :func:`size_cost`: the actuators' size as the
torque range and the drum radius, weighted.

Gradients at an infeasible point of the limits are NaN (see
:func:`jaxcable.limits.accel_limits`): :func:`braking_margin` is NaN there, with NaN gradient.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxcable.errors import InputError
from jaxcable.limits import accel_limits
from jaxcable.model import kinematics
from jaxcable.model.robot import CableRobot
from jaxcable.recovery.rollout import rollout
from jaxcable.recovery.types import FailureCase, Settings, Summary

__all__ = [
    "CostWeights",
    "DEFAULT_WEIGHTS",
    "state_costs",
    "cvar",
    "aggregate",
    "soft_clean",
    "soft_clean_share",
    "recovery_objective",
    "braking_margin",
    "sp_tension_margin",
    "size_cost",
]


@dataclasses.dataclass(frozen=True)
class CostWeights:
    r"""Weights of the smooth recovery cost (static: part of the compilation key).

    Attributes:
        tracking: per m^2 s of squared distance to the SP.
        torque: per (N m)^2 s of torque demand beyond the limits.
        shortfall: per N^2 s of tension shortfall.
        slack: per N^2 s of live tension below ``tau_min`` in the plant.
        tail_level: the CVaR level over the states (0.9: the worst 10 %).
        tail_weight: the CVaR's weight beside the mean (0: the mean only).
        robust: > 0 compresses each state's cost above this size, ``robust log(1 + J/robust)``
            (smooth, monotone, the same to first order for small costs): a state that no
            design recovers (a slack cable and a large shortfall for the whole run) would
            otherwise dominate the mean and the tail and leave no gradient for the others.
            0: the plain sum.
    """

    tracking: float = 1.0
    torque: float = 10.0
    shortfall: float = 1e-2
    slack: float = 1e-2
    tail_level: float = 0.9
    tail_weight: float = 1.0
    robust: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            x = getattr(self, f.name)
            if isinstance(x, bool) or not isinstance(x, int | float) or not x >= 0:
                raise InputError(
                    f"{f.name}: expected a non-negative number, got {x!r}", field=f.name
                )
        if not self.tail_level < 1:
            raise InputError(
                f"tail_level: expected a level in [0, 1), got {self.tail_level}",
                field="tail_level",
            )


#: The default weights.
DEFAULT_WEIGHTS = CostWeights()


def state_costs(summary: Summary, weights: CostWeights = DEFAULT_WEIGHTS) -> jax.Array:
    """Each state's smooth cost ``(B,)`` from its rollout's summary."""
    cost = (
        weights.tracking * summary.tracking_cost
        + weights.torque * summary.torque_excess_cost
        + weights.shortfall * summary.shortfall_cost
        + weights.slack * summary.slack_cost
    )
    if weights.robust:
        cost = weights.robust * jnp.log1p(cost / weights.robust)
    return cost


def cvar(x: jax.Array, level: float) -> jax.Array:
    """The mean of the worst ``ceil((1 - level) n)`` of ``x`` (at least one)."""
    n = x.shape[0]
    k = max(1, int(-(-(1.0 - level) * n // 1)))
    return jnp.mean(jnp.sort(x)[n - k :])


def aggregate(costs: jax.Array, weights: CostWeights = DEFAULT_WEIGHTS) -> jax.Array:
    """Mean plus ``tail_weight`` times the CVaR of the states' costs."""
    out = jnp.mean(costs)
    if weights.tail_weight:
        out = out + weights.tail_weight * cvar(costs, weights.tail_level)
    return out


def soft_clean(summary: Summary, temperature: float = 0.01) -> jax.Array:
    r"""Each state's smooth clean indicator ``(B,)`` in [0, 1] from its rollout's summary:
    ``sigmoid(-limit_excess / temperature)`` where the discrete conditions of a clean recovery
    hold (reached the SP, no connecting-path timeout, no failed connecting-path step, no step
    without an admissible acceleration), else 0. NaN where ``limit_excess`` is NaN."""
    gate = (
        summary.reached_sp
        & ~summary.connect_timeout
        & (summary.connect_failed_steps == 0)
        & (summary.line_infeasible_steps == 0)
    )
    e = summary.limit_excess
    t = jnp.asarray(temperature, e.dtype)
    return jnp.where(gate | jnp.isnan(e), jax.nn.sigmoid(-e / t), 0.0)


def soft_clean_share(summary: Summary, temperature: float = 0.01) -> jax.Array:
    """The mean of :func:`soft_clean` over the batch: the smooth clean share."""
    return jnp.mean(soft_clean(summary, temperature))


def recovery_objective(
    robot: CableRobot,
    cases: FailureCase,
    settings: Settings,
    weights: CostWeights = DEFAULT_WEIGHTS,
):
    r"""The smooth recovery cost of a batch of failure cases (leading axis ``B``), by the
    batch rollout. Returns ``(objective, summary)``; differentiate with ``jax.jacfwd`` (few
    parameters) or ``jax.grad`` w.r.t. the robot, the cases' SPs or the settings' floats."""
    _, summary = rollout(robot, cases, settings)
    return aggregate(state_costs(summary, weights), weights), summary


def braking_margin(
    robot: CableRobot,
    r: jax.Array,
    v: jax.Array,
    sp: jax.Array,
    broken: jax.Array,
    *,
    points: int = 16,
    temperature: float = 0.5,
    actuator: bool = True,
) -> jax.Array:
    r"""Soft maximum [m/s^2] of the exact lower limit ``a_min`` along the lines from the
    failure positions ``r (B, 3)`` to their safe poses ``sp (B, 3)`` (``points`` per line,
    the SP excluded), the velocity along the line at the state's speed ``|v|``. Smaller is
    better (more braking). NaN (and a NaN gradient) if a point on a line is infeasible."""
    s = (jnp.arange(points) / points)[:, None, None]  # (P, 1, 1)
    pts = r[None] + s * (sp - r)[None]  # (P, B, 3)
    d = sp - r
    unit = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    speed = jnp.linalg.norm(v, axis=-1, keepdims=True)
    vel = jnp.broadcast_to(speed * unit, pts.shape)
    lim = accel_limits(
        robot, pts, jnp.broadcast_to(d, pts.shape), vel, broken=broken, actuator=actuator
    )
    a = lim.a_min.reshape(-1)
    t = jnp.asarray(temperature, a.dtype)
    return t * (jax.nn.logsumexp(a / t) - jnp.log(a.shape[0]))


def sp_tension_margin(robot: CableRobot, sp: jax.Array, broken: int) -> jax.Array:
    r"""Margin [N] of the unique static tensions of the three live cables at ``sp`` to their
    bounds (negative: the SP is outside the residual static workspace of cable ``broken``,
    0-based). Exact and smooth away from a change of the closest bound."""
    m = robot.n_cables
    if m != 4:
        raise InputError(
            f"sp_tension_margin: expected a 4-cable robot (3 live cables), got {m}",
            field="anchors",
        )
    live = [i for i in range(m) if i != int(broken)]
    s_live = kinematics.structure_matrix(robot.anchors, sp)[:, jnp.asarray(live)]  # (3, 3)
    w = -robot.mass * robot.gravity
    tau = jnp.linalg.solve(s_live, w)
    lo = tau - robot.tau_min[jnp.asarray(live)]
    hi = robot.tau_max[jnp.asarray(live)] - tau
    return jnp.min(jnp.minimum(lo, hi))


def size_cost(robot: CableRobot, torque: float = 1.0, rho: float = 0.0) -> jax.Array:
    r"""The actuators' size: ``torque`` per N m of the mean torque range ``c_max - c_min``
    plus ``rho`` per m of the mean drum radius."""
    return torque * jnp.mean(robot.c_max - robot.c_min) + rho * jnp.mean(robot.rho)
