r"""Acceleration limits along a direction (paper eqs. 17, 20-22): the public entry points.

:func:`limits_kernel` solves one sample; :func:`accel_limits` broadcasts and ``jax.vmap`` s it
over any common leading batch shape. Methods (``method=``):

* ``"exact"`` (default): the LP optimum, by :func:`~jaxcable.limits.exact.limits_three`
  (three live cables, closed form), :func:`~jaxcable.limits.exact.limits_four` (four live
  cables, Fourier-Motzkin on the tension null space) or
  :func:`~jaxcable.limits.exact.limits_zonotope` (any number, zonotope slabs).
  ``"zonotope"`` forces the last one, useful as a cross-check.
* ``"iterative"``: the paper's real-time method of section 3.2.2
  (:mod:`jaxcable.limits.iterative`), always with actuator dynamics.

``actuator=False`` drops the torque rows: the paper's "previous method".
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.batching import TILE, tiled_vmap
from jaxcable.errors import InputError
from jaxcable.limits.exact import limits_four, limits_three, limits_zonotope
from jaxcable.limits.iterative import (
    DEFAULT_ITERATIONS,
    DEFAULT_SHRINK,
    limits_iterative,
    refine_iterative,
)
from jaxcable.limits.problem import LineProblem, build_problem, is_mask
from jaxcable.model.robot import CableRobot
from jaxcable.model.vectors import reduce_last
from jaxcable.xla import ROLLOUT_OPTIONS, jit_rollout, traced

__all__ = ["Limits", "accel_limits", "limits_kernel", "planning_limits", "METHODS", "LineProblem"]

METHODS = ("exact", "zonotope", "iterative")


class Limits(NamedTuple):
    r"""Acceleration limits along ``d`` [m/s^2]: ``a_min <= a <= a_max`` where ``feasible``;
    both NaN where no tensions satisfy the constraints."""

    a_min: jax.Array
    a_max: jax.Array
    feasible: jax.Array


@partial(jax.jit, static_argnames=("actuator", "method", "iterations", "shrink"))
def limits_kernel(
    robot: CableRobot,
    r: jax.Array,
    d: jax.Array,
    v: jax.Array,
    broken: jax.Array | None = None,
    *,
    actuator: bool = True,
    method: str = "exact",
    iterations: int = DEFAULT_ITERATIONS,
    shrink: float = DEFAULT_SHRINK,
) -> Limits:
    r"""Limits for one sample: ``r``, ``d``, ``v`` of shape ``(3,)``, ``broken`` a scalar
    integer (0-based), a boolean mask ``(m,)`` of the broken cables (any number; the exact
    method is then the zonotope one, for every live set in one program) or None (intact). No
    validation of values (see :func:`accel_limits`); jitted, and meant to be called inside the
    caller's ``jax.vmap`` / ``jax.jit``."""
    p, solver = _problem(robot, r, d, v, broken, method)
    if method == "iterative":
        return Limits(*limits_iterative(p, iterations, shrink))
    return Limits(*solver(p, actuator))


def _problem(robot, r, d, v, broken, method):
    r"""The :class:`LineProblem` of one sample and the exact solver for its live cables (the
    zonotope one with ``method="zonotope"`` or a mask of broken cables); input errors raised."""
    m = robot.n_cables
    if method not in METHODS:
        raise InputError(f"method: expected one of {METHODS}, got {method!r}", field="method")
    if is_mask(broken):
        if method == "iterative":
            raise InputError(
                "method: the iterative method takes one broken cable (an index), not a mask of "
                "several; use method='exact'",
                field="method",
            )
        return build_problem(robot, r, d, v, broken), limits_zonotope
    k = m if broken is None else m - 1
    if k < 3:
        raise InputError(
            f"broken: {m} cables with one broken leave {k} live; the limits need at least 3",
            field="broken",
        )
    solver = {3: limits_three, 4: limits_four}.get(k, limits_zonotope)
    if method == "zonotope":
        solver = limits_zonotope
    return build_problem(robot, r, d, v, broken), solver


def planning_limits(
    robot: CableRobot,
    r: jax.Array,
    d: jax.Array,
    v: jax.Array,
    broken: jax.Array | None = None,
    *,
    actuator,
    iterative,
    iterations: int = DEFAULT_ITERATIONS,
    shrink: float = DEFAULT_SHRINK,
) -> Limits:
    r""":func:`limits_kernel` for the planning variants as data (one sample, inside the
    rollout's trace): ``actuator`` and ``iterative`` are Python bools or traced boolean
    scalars shared by the batch (the variant's, :mod:`jaxcable.recovery.rollout`), and the
    result is :func:`limits_kernel`'s with ``actuator=actuator`` and ``method="exact"``, or
    with ``method="iterative"`` where ``iterative``.

    One copy of the exact kernel serves every variant: the torque rows are selected as data
    (:mod:`jaxcable.limits.exact`), and the iterative method's first step, the exact limits
    without torque rows, is the same kernel with ``actuator`` False; its refinement runs
    under a ``lax.cond`` on ``iterative``, so only where it applies (the flag is the batch's,
    not per sample). A planning program held a kernel per variant at every call site before
    (three copies, ~16 % of the study's rollout program)."""
    if is_mask(broken) and iterative is not False:
        raise InputError(
            "iterative: the iterative method takes one broken cable (an index), not a mask of "
            "several; plan with the exact method",
            field="iterative",
        )
    p, solver = _problem(robot, r, d, v, broken, "iterative" if iterative is True else "exact")
    if iterative is False:
        return Limits(*solver(p, actuator))
    if iterative is True:
        return Limits(*limits_iterative(p, iterations, shrink))
    start = solver(p, jnp.logical_and(actuator, jnp.logical_not(iterative)))
    out = jax.lax.cond(
        iterative, lambda x: refine_iterative(p, x, iterations, shrink), lambda x: x, start
    )
    return Limits(*out)


@partial(
    jit_rollout,
    keep=("limits.accel_limits",),  # kept traced in the command line's runs (jaxcable.xla)
    static_argnames=(
        "batch",
        "dtype",
        "actuator",
        "method",
        "iterations",
        "shrink",
        "intact",
        "tile",
    ),
)
def _batched(
    robot, r, d, v, broken, *, batch, dtype, actuator, method, iterations, shrink, intact, tile
):
    """The whole of :func:`accel_limits` after validation, as one XLA program: dtype
    conversion, broadcasting to ``batch``, the vmapped kernel, the NaN-derivative term and the
    reshape to ``batch``. One program, not a dozen eager ops on ``(n,)`` / ``(n, 3)`` arrays
    (each a separate pass over memory); ``broken`` stays traced (one compilation for every
    cable index). With ``tile`` the kernel runs in tiles of at most that many samples
    (:func:`~jaxcable.batching.tiled_vmap`; see :func:`_tile`)."""
    n = int(np.prod(batch))
    flat = [jnp.broadcast_to(x.astype(dtype), batch + (3,)).reshape(n, 3) for x in (r, d, v)]
    kernel = partial(
        limits_kernel, actuator=actuator, method=method, iterations=iterations, shrink=shrink
    )
    if intact:
        out = tiled_vmap(lambda r_, d_, v_: kernel(robot, r_, d_, v_, None), flat, tile)
    else:
        # A scalar broken index (or one mask) is shared by the batch (not broadcast): one
        # select per cable.
        per_sample = broken.ndim > (1 if broken.dtype == bool else 0)
        if per_sample:
            tail = broken.shape[-1:] if broken.dtype == bool else ()
            broken = jnp.broadcast_to(broken, batch + tail).reshape((n,) + tail)
            out = tiled_vmap(
                lambda r_, d_, v_, b_: kernel(robot, r_, d_, v_, b_), [*flat, broken], tile
            )
        else:
            out = tiled_vmap(lambda r_, d_, v_: kernel(robot, r_, d_, v_, broken), flat, tile)
    a_min, a_max, ok = out
    poison = nan_derivative(ok, robot, flat)
    return Limits(*(x.reshape(batch) for x in (a_min + poison, a_max + poison, ok)))


def accel_limits(
    robot: CableRobot,
    r,
    d,
    v=None,
    *,
    broken=None,
    actuator: bool = True,
    method: str = "exact",
    iterations: int = DEFAULT_ITERATIONS,
    shrink: float = DEFAULT_SHRINK,
) -> Limits:
    r"""Smallest and largest acceleration along ``d`` that the cables (and motors) can give.

    Solves, exactly, the LP of eqs. 20-22 with the torque rows of eq. 17:

    .. math::
        a_{\max / \min} = \max / \min\, a \ \text{s.t.}\ S\tau + m g = m a d,\
        \tau_{\min} \le \tau \le \tau_{\max},\ \tau_{broken} = 0,\
        c_{\min} \le c_i \le c_{\max}\ (\text{live } i,\ \text{if } actuator)

    with the torque ``c_i = (j_m/rho) l''_i + (b/rho) l'_i - rho tau_i`` (eq. 7) at
    ``r'' = a d``, so the limits depend on the velocity ``v`` through ``l'`` and ``u'``.

    Args:
        robot: the robot (its leaves may be traced; it is not batched here: ``jax.vmap`` over
            robots at the call site).
        r: ``(..., 3)`` positions [m].
        d: ``(..., 3)`` directions; normalised internally (zero length: infeasible, NaN).
        v: ``(..., 3)`` velocities [m/s]; zero if None.
        broken: None (intact robot), or the 0-based index of the broken cable (paper cable 3 is
            index 2), a scalar or an integer array broadcasting with the batch, or a boolean
            mask ``(..., m)`` of the broken cables (one or more; e.g. two of an 8-cable
            robot), shared or per sample. Concrete indices out of ``[0, m)`` and masks leaving
            fewer than 3 live cables raise :class:`~jaxcable.errors.InputError` (a
            ``ValueError``); traced out-of-range indices give infeasible NaN results.
        actuator: include the motor-torque rows (False: the paper's previous method).
        method: ``"exact"``, ``"zonotope"`` (exact, forced general solver) or ``"iterative"``
            (the paper's section 3.2.2; ``iterations`` and ``shrink`` tune it).

    Returns:
        :class:`Limits` with arrays of the broadcast batch shape. Positions on a live anchor,
        poses whose live cables do not span R^3, and poses with no admissible tensions are
        ``feasible=False`` with NaN limits.

    Raises:
        InputError: wrong shapes, an unknown method, a concrete ``broken`` out of range, or
            fewer than 3 live cables.
    """
    if method not in METHODS:
        raise InputError(f"method: expected one of {METHODS}, got {method!r}", field="method")
    r = jnp.asarray(r)
    d = jnp.asarray(d)
    dtype = jnp.result_type(r.dtype, d.dtype, robot.anchors.dtype, float)
    # The dtype conversion and the broadcasting happen inside the jitted program (no eager
    # copies); a missing ``v`` is a zero array as before (not a folded constant: same program).
    v = jnp.zeros(r.shape, dtype) if v is None else jnp.asarray(v)
    for name, x in (("r", r), ("d", d), ("v", v)):
        if x.ndim < 1 or x.shape[-1] != 3:
            raise InputError(f"{name}: expected shape (..., 3), got {tuple(x.shape)}", field=name)
    shapes = [r.shape[:-1], d.shape[:-1], v.shape[:-1]]
    m = robot.n_cables
    intact = broken is None
    if not intact and jnp.asarray(broken).dtype == bool:
        broken = jnp.asarray(broken)
        if broken.ndim < 1 or broken.shape[-1] != m:
            raise InputError(
                f"broken: a mask of the broken cables needs shape (..., {m}), got "
                f"{tuple(broken.shape)}",
                field="broken",
            )
        if not isinstance(broken, jax.core.Tracer):
            live = m - np.asarray(broken).sum(axis=-1)
            if np.any(live < 3):
                raise InputError(
                    f"broken: {m} cables with {m - int(live.min())} broken leave "
                    f"{int(live.min())} live; the limits need at least 3",
                    field="broken",
                )
        if method == "iterative":
            raise InputError(
                "method: the iterative method takes one broken cable (an index), not a mask of "
                "several; use method='exact'",
                field="method",
            )
        shapes.append(broken.shape[:-1])
    elif not intact:
        broken = jnp.asarray(broken)
        if not jnp.issubdtype(broken.dtype, jnp.integer):
            raise InputError(
                f"broken: expected an integer cable index or a boolean mask of the broken "
                f"cables, got dtype {broken.dtype}",
                field="broken",
            )
        if m - 1 < 3:
            raise InputError(
                f"broken: {m} cables with one broken leave {m - 1} live; the limits need 3",
                field="broken",
            )
        if not isinstance(broken, jax.core.Tracer):
            bad = (np.asarray(broken) < 0) | (np.asarray(broken) >= m)
            if np.any(bad):
                raise InputError(
                    f"broken: expected a 0-based cable index in [0, {m - 1}] "
                    f"(paper cable 3 is index 2), got {np.asarray(broken).tolist()}",
                    field="broken",
                )
            # A checked concrete index in one integer dtype: an int32 or a NumPy scalar index
            # reuses the program compiled for a Python int (traced ones are left as they are).
            broken = broken.astype(jnp.int_)
        shapes.append(broken.shape)
    try:
        batch = np.broadcast_shapes(*shapes)
    except ValueError:
        raise InputError(
            f"r, d, v and broken must broadcast to a common batch shape, got {shapes}", field="r"
        ) from None
    return _batched(
        robot,
        r,
        d,
        v,
        broken,
        tile=_tile(robot, r, d, v, broken),
        batch=tuple(batch),
        dtype=jnp.dtype(dtype),
        actuator=bool(actuator),
        method=method,
        iterations=int(iterations),
        shrink=float(shrink),
        intact=intact,
    )


def _tile(*args) -> int | None:
    r"""Tiles for a top-level call on the CPU, none otherwise.

    On XLA:CPU the kernel, tile by tile (:data:`~jaxcable.batching.TILE` samples), runs ~3x
    faster over large batches (its intermediates stay in cache). That holds for the classic
    loop emitters (:mod:`jaxcable.xla`), which only a top-level call compiles with; with the
    default emitters the tiled loop ran slower than one pass. Inside a caller's transform, on
    other jaxlibs and on accelerators (which want the whole batch at once) the batch is one
    ``vmap``."""
    if not ROLLOUT_OPTIONS or traced(args) or jax.default_backend() != "cpu":
        return None
    return TILE


def nan_derivative(ok, shared, per_sample=()) -> jax.Array:
    r"""0 where ``ok``, NaN where not, with a NaN derivative w.r.t. every input there
    (forward and reverse mode): an infeasible limit is a NaN constant, and its derivative,
    0 by the kernels' masking, would be a silent lie. ``coef * 0 * input`` carries it (XLA
    does not fold ``0 * x``: IEEE), with ``coef`` 0 where feasible (exact values, zero
    derivative) and NaN where not. In reverse mode a masked-out infeasible sample
    (``where(feasible, a, 0)``) still gives NaN: drop such samples by indexing, or use
    forward mode (``jax.jacfwd``), where masking works."""

    def null(x):
        return 0.0 * jnp.where(jnp.isfinite(x), x, 0.0)

    # ``shared`` (a pytree: the robot) reaches every sample; ``per_sample`` arrays have the
    # leading shape of ``ok`` (a trailing axis is summed).
    zero = sum(jnp.sum(null(leaf)) for leaf in jax.tree_util.tree_leaves(shared))
    for x in per_sample:
        x = null(jnp.asarray(x))
        # A short trailing axis is summed by unrolled adds (elementwise: it fuses with the
        # kernel's loops, where ``jnp.sum`` materialised ``(n, 3)`` temporaries). The terms are
        # signed zeros, so the order of the sum does not change a bit.
        zero = zero + (x if x.ndim == jnp.ndim(ok) else reduce_last(jnp.add, x))
    zero = jnp.asarray(zero)
    coef = jnp.where(ok, jnp.zeros((), zero.dtype), jnp.asarray(jnp.nan, zero.dtype))
    return coef * zero
