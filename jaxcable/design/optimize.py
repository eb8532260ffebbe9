r"""Bounded minimisation, behind one function: the only module that imports jaxopt
(archived upstream; to swap the optimiser, change this module only).

:func:`minimize_bounded` runs L-BFGS-B through jaxopt's ``ScipyBoundedMinimize`` (SciPy's
L-BFGS-B driven with JAX values and gradients). The user's value-and-gradient is called with
concrete arrays only, so that its one compilation serves every evaluation: jaxopt's native
``LBFGSB`` runs its line search inside ``lax.cond`` / ``while_loop``, which traces (and
compiles) the whole batch-rollout gradient again inside the optimiser (~10 min here for one
iteration). Every iterate is reported to ``on_iterate``; a run restarts from a given iterate
(SciPy's curvature memory is not kept across a restart: a resumed run may take a few more
iterations than an uninterrupted one).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["Iterate", "minimize_bounded"]


class Iterate(NamedTuple):
    """One iterate: its index (0: the start), ``x``, the objective there, the projected
    gradient's norm (in the box scaled to ``[0, 1]``), the step's length in ``x`` and the
    number of objective evaluations so far."""

    iteration: int
    x: np.ndarray
    value: float
    grad_norm: float
    step: float
    evaluations: int


def minimize_bounded(
    value_and_grad: Callable,
    x0,
    lower,
    upper,
    *,
    maxiter: int = 30,
    tol: float = 1e-6,
    start: int = 0,
    on_iterate: Callable[[Iterate], None] | None = None,
) -> Iterate:
    r"""Minimise ``f`` over the box ``[lower, upper]`` by L-BFGS-B; returns the last iterate.

    ``value_and_grad(x) -> (f, df/dx)`` (jit it yourself). The search runs in the box scaled
    to ``[0, 1]`` (variables of different units). ``on_iterate`` gets the start (as iteration
    ``start``) and every iterate after it; at most ``maxiter - start`` iterations (a resumed
    run does the rest), fewer when the projected gradient's norm is below ``tol``.
    """
    from jaxopt import ScipyBoundedMinimize

    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    scale = upper - lower
    seen: dict[bytes, tuple[float, np.ndarray]] = {}
    count = [0]

    def scaled(y):
        y = np.asarray(y, float)
        key = y.tobytes()
        if key not in seen:
            value, grad = value_and_grad(jnp.asarray(lower + scale * y))
            seen[key] = (float(value), np.asarray(grad, float) * scale)
            count[0] += 1
        value, grad = seen[key]
        return value, grad

    y0 = np.clip((np.asarray(x0, float) - lower) / scale, 0.0, 1.0)
    v0, g0 = scaled(y0)
    last = [Iterate(start, lower + scale * y0, v0, _pg_norm(y0, g0), 0.0, count[0])]
    if on_iterate:
        on_iterate(last[0])
    if start >= maxiter or last[0].grad_norm < tol:
        return last[0]

    def callback(yk):
        yk = np.asarray(yk, float)
        value, grad = scaled(yk)
        x = lower + scale * yk
        it = Iterate(
            last[0].iteration + 1,
            x,
            value,
            _pg_norm(yk, grad),
            float(np.linalg.norm(x - last[0].x)),
            count[0],
        )
        last[0] = it
        if on_iterate:
            on_iterate(it)

    solver = ScipyBoundedMinimize(
        fun=lambda y: scaled(y),
        value_and_grad=True,
        method="L-BFGS-B",
        maxiter=maxiter - start,
        tol=tol,
        callback=callback,
        jit=False,
    )
    solver.run(y0, bounds=(np.zeros_like(y0), np.ones_like(y0)))
    return last[0]


def _pg_norm(y, grad) -> float:
    """The norm of the projected gradient in the unit box."""
    y, g = np.asarray(y), np.asarray(grad)
    pg = y - np.clip(y - g, 0.0, 1.0)
    return float(np.linalg.norm(pg))
