r"""Tuning a design by gradients: the safe poses, actuator and strategy floats
(:class:`~jaxcable.design.variables.DesignSpace`) against the smooth recovery cost of a batch
of training failure states, a safe-pose constraint and a size cost; verified on held-out
failure states by full, unsmoothed batch rollouts (a failure study, not the objective).

The objective of a design ``x`` (:func:`objective`):

.. math::
    J(x) = \mathrm{mean}_s J_s + w_{tail} \mathrm{CVaR}_{\alpha}(J_s)
         + w_{sp} \sum_b (\delta - \mathrm{margin}_b)_+^2 + \mathrm{size}(x)

with ``J_s`` the smooth cost of training state ``s`` (:mod:`jaxcable.design.objectives`),
``margin_b`` the static tension margin [N] at the SP of broken cable ``b`` and ``delta`` the
margin asked for. Its gradient is forward mode (``jax.jacfwd``: a design has few variables,
the rollout many steps), through the batch rollout.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.design.objectives import (
    DEFAULT_WEIGHTS,
    CostWeights,
    aggregate,
    size_cost,
    sp_tension_margin,
    state_costs,
)
from jaxcable.design.variables import DesignSpace
from jaxcable.errors import InputError
from jaxcable.recovery.rollout import rollout
from jaxcable.recovery.types import FailureCase
from jaxcable.studies.engine import compute
from jaxcable.studies.spec import StudySpec

__all__ = ["TuneSpec", "objective", "value_and_grad", "evaluate", "held_out_metrics"]


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    r"""A tuning problem.

    Attributes:
        training: the training failure states, robot, settings and SPs (a study; its first
            planning variant is the one tuned).
        held_out: the held-out failure states (a study with another seed).
        space: the design variables.
        weights: the smooth recovery cost's weights.
        sp_margin_N: the static tension margin [N] asked for at each SP; sp_weight: per N^2
            of margin missing.
        size_torque, size_rho: the size cost per N m of torque range and per m of drum radius.
        maxiter: L-BFGS-B iterations.
        name, description, text, source: labels and the file's text and path.
    """

    training: StudySpec
    held_out: StudySpec
    space: DesignSpace
    weights: CostWeights = DEFAULT_WEIGHTS
    sp_margin_N: float = 2.0
    sp_weight: float = 1.0
    size_torque: float = 0.0
    size_rho: float = 0.0
    maxiter: int = 20
    name: str = "tune"
    description: str = ""
    text: str = ""
    source: str = ""

    def __post_init__(self):
        for name in ("sp_margin_N", "sp_weight", "size_torque", "size_rho"):
            x = getattr(self, name)
            if not (isinstance(x, int | float) and np.isfinite(x) and x >= 0):
                raise InputError(f"{name}: expected a non-negative number, got {x!r}", field=name)
        if not (isinstance(self.maxiter, int) and self.maxiter >= 1):
            raise InputError(
                f"maxiter: expected an integer >= 1, got {self.maxiter!r}", field="maxiter"
            )
        if not np.any(self.training.states.in_workspace):
            raise InputError(
                "training: no training state lies in the nominal workspace", field="states"
            )

    @property
    def planning(self) -> str:
        return self.training.planning[0]


def _cases(states, sp: dict) -> tuple[FailureCase, np.ndarray]:
    """The simulated states as cases, their SPs taken (traced) from ``sp``."""
    run = np.flatnonzero(states.in_workspace)
    sub = states.take(run)
    cases = sub.cases()
    keys = sorted(sp)
    table = jnp.stack([jnp.asarray(sp[b], cases.sp.dtype) for b in keys])
    row = np.searchsorted(np.asarray(keys), np.asarray(sub.broken))
    return dataclasses.replace(cases, sp=table[row]), run


def objective(spec: TuneSpec, x):
    r"""``(J, parts)`` of the design ``x`` on the training states; ``parts``: the recovery
    cost, the SP penalty, the size cost and the rollout's summary."""
    settings0 = spec.training.settings_at(spec.planning, {})
    robot, settings, sp = spec.space.apply(x, spec.training.robot, settings0, spec.training.sp)
    cases, _ = _cases(spec.training.states, sp)
    _, summary = rollout(robot, cases, settings)
    recovery = aggregate(state_costs(summary, spec.weights), spec.weights)
    margins = jnp.stack([sp_tension_margin(robot, p, b) for b, p in sorted(sp.items())])
    penalty = spec.sp_weight * jnp.sum(jnp.maximum(spec.sp_margin_N - margins, 0.0) ** 2)
    size = size_cost(robot, spec.size_torque, spec.size_rho)
    parts = {"recovery": recovery, "sp_penalty": penalty, "size": size, "summary": summary}
    return recovery + penalty + size, parts


def value_and_grad(spec: TuneSpec):
    r"""A jitted ``x -> (J, dJ/dx)`` (forward mode)."""

    def f(x):
        value, _ = objective(spec, x)
        return value, value

    jac = jax.jacfwd(f, has_aux=True)

    @jax.jit
    def vg(x):
        grad, value = jac(x)
        return value, grad

    return vg


def design_study(spec: TuneSpec, x, study: StudySpec) -> StudySpec:
    """``study`` (its states, robot, settings) with the design ``x`` applied (concrete)."""
    robot, settings, sp = spec.space.apply(
        jnp.asarray(x, float), study.robot, study.settings, study.sp
    )
    sp = {b: np.asarray(p, float) for b, p in sp.items()}
    states = study.states
    per_state = np.stack([sp[int(b)] for b in np.asarray(states.broken)])
    states = dataclasses.replace(states, sp=per_state)
    robot = jax.tree_util.tree_map(np.asarray, robot)
    settings = jax.tree_util.tree_map(lambda v: float(np.asarray(v)), settings)
    return dataclasses.replace(
        study, robot=robot, settings=settings, sp=sp, states=states, planning=(spec.planning,)
    )


def held_out_metrics(ds) -> dict:
    r"""The held-out verdict of a study dataset (one planning variant): the share of clean
    recoveries and of states that reached the SP, and the recovery time's p50 / p95 over the
    states that reached it [s]; the unsmoothed rollouts' own metrics."""
    d = ds.isel(planning=0)
    sim = np.asarray(d.simulated, bool)
    clean = np.asarray(d.clean, bool)[sim]
    reached = np.asarray(d.reached_sp, bool)[sim]
    t = np.asarray(d.recovery_time_s, float)[sim]
    t = t[np.isfinite(t)]
    p50, p95 = np.percentile(t, [50, 95]).tolist() if t.size else [float("nan")] * 2
    return {
        "states": int(sim.sum()),
        "clean_share": float(clean.mean()),
        "reached_share": float(reached.mean()),
        "recovery_time_p50_s": p50,
        "recovery_time_p95_s": p95,
        "torque_saturated_share": float((np.asarray(d.torque_saturated_steps)[sim] > 0).mean()),
    }


def evaluate(spec: TuneSpec, x, study: StudySpec | None = None, chunk_states: int = 512) -> dict:
    r""":func:`held_out_metrics` of the design ``x`` on ``study`` (default: the held-out
    states), by full batch rollouts."""
    study = design_study(spec, x, spec.held_out if study is None else study)
    ds = compute(study, min(chunk_states, study.states.n))
    return held_out_metrics(ds)
