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

The outcome (:class:`Outcome`) carries SciPy's success flag, status code, iteration and
evaluation counts as jaxopt reports them (``ScipyMinimizeInfo``). jaxopt does not pass SciPy's
message text on, so :attr:`Outcome.message` is ours: the meaning of the status code in SciPy's
L-BFGS-B (0: converged, 1: the iteration or evaluation limit was reached, 2: stopped
abnormally, e.g. a failed line search) and the projected gradient's norm at the end.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["Iterate", "Outcome", "minimize_bounded"]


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


#: The meaning of SciPy's L-BFGS-B status codes (``scipy.optimize.minimize``, ``_lbfgsb_py``).
_STATUS = {
    0: "converged (SciPy L-BFGS-B: the relative reduction of the objective or the projected "
    "gradient's max-norm fell below tol)",
    1: "stopped: the iteration or evaluation limit was reached",
    2: "stopped abnormally (SciPy L-BFGS-B status 2, e.g. the line search failed)",
}


class Outcome(NamedTuple):
    r"""The end of a :func:`minimize_bounded` call.

    Attributes:
        last: the last iterate (:class:`Iterate`; its index counts from the first start of the
            run, resumes included).
        success, status: SciPy's flag and status code (0 converged, 1 a limit reached,
            2 abnormal); for a call that did not start SciPy (the start at ``maxiter``, or its
            projected gradient below ``tol``) the equivalent codes.
        message: the status in words, with the final projected gradient's norm (ours: jaxopt
            drops SciPy's text).
        iterations: SciPy's iterations in this call (a resumed run's earlier ones not counted).
        evaluations: the distinct evaluations of ``value_and_grad`` in this call (SciPy
            counts a point it asks for again once more).
    """

    last: Iterate
    success: bool
    status: int
    message: str
    iterations: int
    evaluations: int

    def as_dict(self) -> dict:
        """The status fields as plain JSON values (not the iterate)."""
        return {
            "success": bool(self.success),
            "status": int(self.status),
            "message": self.message,
            "iterations": int(self.iterations),
            "evaluations": int(self.evaluations),
        }


def minimize_bounded(
    value_and_grad: Callable,
    x0,
    lower,
    upper,
    *,
    maxiter: int = 30,
    maxfun: int | None = None,
    tol: float = 1e-6,
    start: int = 0,
    on_iterate: Callable[[Iterate], None] | None = None,
) -> Outcome:
    r"""Minimise ``f`` over the box ``[lower, upper]`` by L-BFGS-B; returns the
    :class:`Outcome` (the last iterate and the optimiser's status).

    ``value_and_grad(x) -> (f, df/dx)`` (jit it yourself). The search runs in the box scaled
    to ``[0, 1]`` (variables of different units). ``on_iterate`` gets the start (as iteration
    ``start``) and every iterate after it; at most ``maxiter - start`` iterations (a resumed
    run does the rest), fewer when the projected gradient's norm is below ``tol``.
    ``maxfun``: at most this many evaluations of ``value_and_grad`` in this call, the line
    searches' included (None: no cap but SciPy's own). Each costs a gradient through the
    rollout and a line search along a poor gradient can take 20; SciPy checks its own
    ``maxfun`` only between iterations, so the cap is kept here: the evaluation past it
    stops the search (status 1, the last accepted iterate returned).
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
            if maxfun is not None and count[0] >= maxfun:
                raise _Budget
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
    if start >= maxiter:
        return Outcome(last[0], False, 1, f"stopped: the start is at maxiter = {maxiter}", 0, 0)
    if not (np.isfinite(v0) and np.all(np.isfinite(g0))):  # SciPy would search along NaN
        return Outcome(
            last[0],
            False,
            2,
            "stopped: the objective or its gradient is not finite at the start (value "
            f"{v0:.6g}, gradient {np.round(g0 / scale, 6).tolist()})",
            0,
            count[0],
        )
    if last[0].grad_norm < tol:
        return Outcome(
            last[0],
            True,
            0,
            f"converged at the start: projected gradient norm {last[0].grad_norm:.3g} < tol",
            0,
            0,
        )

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
    try:
        info = solver.run(y0, bounds=(np.zeros_like(y0), np.ones_like(y0))).state
    except _Budget:
        return Outcome(
            last[0],
            False,
            1,
            f"stopped: the evaluation limit maxfun = {maxfun} was reached; projected "
            f"gradient norm {last[0].grad_norm:.3g}",
            last[0].iteration - start,
            count[0],
        )
    status = int(info.status)
    message = _STATUS.get(status, f"SciPy L-BFGS-B status {status}")
    return Outcome(
        last[0],
        bool(info.success),
        status,
        f"{message}; projected gradient norm {last[0].grad_norm:.3g}",
        int(info.iter_num),
        count[0],  # distinct evaluations (SciPy's count repeats the cached ones)
    )


class _Budget(Exception):
    """The evaluation cap (``maxfun``) of :func:`minimize_bounded` was reached."""


def _pg_norm(y, grad) -> float:
    """The norm of the projected gradient in the unit box."""
    y, g = np.asarray(y), np.asarray(grad)
    pg = y - np.clip(y - g, 0.0, 1.0)
    return float(np.linalg.norm(pg))
