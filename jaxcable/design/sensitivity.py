r"""Sensitivity: elasticities ``d log metric / d log param`` of batch metrics with respect to
every robot, actuator and strategy float, by forward-mode derivatives (one JVP per
parameter), each checked against a central finite difference through the same compiled batch
program.

A parameter is scaled by a factor ``s`` (``p -> s p``, at ``s = 1``); the elasticity is
``(1 / M) dM/ds``. Per-cable fields are scaled together (all cables); the anchors are scaled
about their centroid (the frame grows or shrinks, the SPs and failure states stay put);
gravity is ``g``'s magnitude. Floats that are 0 (``detection_delay``, ``limits_resolution`` by
default) have no elasticity and are left out.

The metrics (batch means over the failure states; :data:`METRICS`): the smooth recovery cost
(:mod:`jaxcable.design.objectives`), the smallest live tension, the largest torque demand, and
the limits ``a_min`` / ``a_max`` at the SP along the line from the failure point at rest.
Metrics that are a minimum or maximum over time or cables switch their active element at
kinks: there the derivative is one-sided and a finite difference that straddles the kink
disagrees; such rows are flagged, not hidden.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.design.objectives import DEFAULT_WEIGHTS, CostWeights, aggregate, state_costs
from jaxcable.design.variables import ROBOT_FLOATS, SETTINGS_FLOATS
from jaxcable.limits import accel_limits
from jaxcable.model.robot import CableRobot
from jaxcable.recovery.rollout import rollout
from jaxcable.recovery.types import FailureCase, Settings
from jaxcable.xla import jit_rollout

__all__ = [
    "ROBOT_PARAMS",
    "SETTINGS_PARAMS",
    "METRICS",
    "Sensitivity",
    "parameters",
    "elasticities",
]

#: Every robot float (the anchors and gravity besides the design variables' fields).
ROBOT_PARAMS = ("anchors", "gravity", *ROBOT_FLOATS)
#: Every strategy float.
SETTINGS_PARAMS = SETTINGS_FLOATS
METRICS = (
    "recovery_cost",
    "min_live_tension_N",
    "max_torque_demand_Nm",
    "a_min_at_sp",
    "a_max_at_sp",
)


@dataclasses.dataclass(frozen=True)
class Sensitivity:
    r"""Elasticities ``(metrics, params)`` by forward mode and by central finite differences
    (relative step ``h``), the metrics' values, and ``agree`` (within ``1e-3 + 1e-2 |fd|``)."""

    metrics: tuple[str, ...]
    params: tuple[str, ...]
    values: np.ndarray
    elasticity: np.ndarray
    elasticity_fd: np.ndarray
    agree: np.ndarray
    h: float

    def rows(self) -> list[dict]:
        """One row per (metric, parameter), by decreasing |elasticity| within each metric."""
        out = []
        for i, m in enumerate(self.metrics):
            order = np.argsort(-np.abs(np.nan_to_num(self.elasticity[i])), kind="stable")
            for j in order:
                out.append(
                    {
                        "metric": m,
                        "param": self.params[j],
                        "elasticity": float(self.elasticity[i, j]),
                        "elasticity_fd": float(self.elasticity_fd[i, j]),
                        "agree": bool(self.agree[i, j]),
                    }
                )
        return out


def parameters(robot: CableRobot, settings: Settings) -> tuple[str, ...]:
    """The parameters with an elasticity: every robot and strategy float that is not 0."""
    names = [f"robot.{p}" for p in ROBOT_PARAMS]
    names += [f"settings.{p}" for p in SETTINGS_PARAMS if np.any(getattr(settings, p) != 0)]
    return tuple(n for n in names if np.any(np.asarray(_get(robot, settings, n)) != 0))


def _get(robot, settings, name):
    kind, field = name.split(".")
    return getattr(robot if kind == "robot" else settings, field)


def _scaled(robot, settings, names, s):
    rc, sc = {}, {}
    for i, name in enumerate(names):
        kind, field = name.split(".")
        if kind == "robot":
            value = getattr(robot, field)
            if field == "anchors":
                c = jnp.mean(value, axis=0, keepdims=True)
                rc[field] = c + s[i] * (value - c)
            else:
                rc[field] = s[i] * value
        else:
            sc[field] = s[i] * getattr(settings, field)
    robot = robot.replace(**rc) if rc else robot
    settings = dataclasses.replace(settings, **sc) if sc else settings
    return robot, settings


def metric_fn(
    robot: CableRobot,
    cases: FailureCase,
    settings: Settings,
    names: tuple[str, ...],
    weights: CostWeights = DEFAULT_WEIGHTS,
) -> Callable:
    r"""``s (P,) -> metrics (len(METRICS),)`` at the parameters scaled by ``s``."""

    def f(s):
        rob, st = _scaled(robot, settings, names, s)
        _, summary = rollout(rob, cases, st)
        cost = aggregate(state_costs(summary, weights), weights)
        d = cases.sp - cases.r_fail
        lim = accel_limits(rob, cases.sp, d, None, broken=cases.broken)
        return jnp.stack(
            [
                cost,
                jnp.mean(summary.min_live_tension_N),
                jnp.mean(summary.max_torque_demand_Nm),
                jnp.mean(lim.a_min),
                jnp.mean(lim.a_max),
            ]
        )

    return f


def elasticities(
    robot: CableRobot,
    cases: FailureCase,
    settings: Settings,
    names: tuple[str, ...] | None = None,
    *,
    weights: CostWeights = DEFAULT_WEIGHTS,
    h: float = 1e-5,
    progress: Callable[[str], None] | None = None,
) -> Sensitivity:
    r"""The elasticities of :data:`METRICS` (batch means over ``cases``) with respect to
    ``names`` (default :func:`parameters`): one forward-mode derivative (JVP) per parameter,
    each beside a central finite difference (``2 P`` batch rollouts).

    Everything runs through one compiled program, ``(s, e) -> (f(s), f'(s) e)``: the
    Jacobian's columns are its JVPs along the unit vectors, the values and the finite
    differences its primal output (tangent 0). Measured (2026-12-22, 6 states, 3 parameters,
    2-core CPU): ``jit(jacfwd(f))`` compiled in 72 s and the JVP in 46 s, beside the
    ``jit(f)`` of the finite differences (~20-36 s) that it now replaces; a JVP costs ~2-3
    rollouts to run, small beside the compilations at the sizes of a sensitivity study.
    """
    names = parameters(robot, settings) if names is None else tuple(names)
    f = metric_fn(robot, cases, settings, names, weights)
    fj = jit_rollout(lambda s, e: jax.jvp(f, (s,), (e,)))
    p = len(names)
    ones, eye, still = np.ones(p), np.eye(p), np.zeros(p)  # still: the tangent 0
    say = progress or (lambda msg: None)
    say(f"forward-mode derivatives over {p} parameters")
    values = np.asarray(fj(ones, still)[0])
    jac = np.empty((len(METRICS), p))
    fd = np.empty_like(jac)
    for j, name in enumerate(names):
        say(f"parameter {j + 1}/{p}: {name} (derivative, finite difference)")
        jac[:, j] = np.asarray(fj(ones, eye[j])[1])
        plus, minus = (np.asarray(fj(ones + sign * h * eye[j], still)[0]) for sign in (1, -1))
        fd[:, j] = (plus - minus) / (2 * h)
    with np.errstate(divide="ignore", invalid="ignore"):
        el, el_fd = jac / values[:, None], fd / values[:, None]
    agree = np.abs(el - el_fd) <= 1e-3 + 1e-2 * np.abs(el_fd)
    return Sensitivity(METRICS, names, values, el, el_fd, agree, h)
