r"""The sweep engine: a :class:`~jaxcable.maps.spec.SweepSpec` evaluated chunk by chunk.

:func:`plan` lays a spec's items out on its labelled dimensions and cuts them into chunks;
:func:`iter_chunks` evaluates the chunks with one jitted kernel per variant (the single-sample
:func:`jaxcable.limits.limits_kernel`, vmapped, sharded over all local devices);
:func:`compute` keeps the results in memory as an :class:`xarray.Dataset`
(:mod:`jaxcable.maps.dataset`); :func:`jaxcable.runs.run_sweep` writes them to a
resumable Zarr store.

Directions: towards the target ``d = target - r`` (zero within :data:`AT_TARGET` of the target
itself, which is then infeasible, NaN); fixed or sphere unit vectors; on a line
``r = c + s e`` the motion is along ``d = -e`` for every signed distance ``s`` (towards the
centre from the ``s > 0`` side, the way a straight-line stop that overshoots continues; our
reading of Fig. 7). The end effector moves
along ``d`` at ``speed`` (``v = speed d / |d|``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.chunks import Plan, plan_chunks
from jaxcable.limits.api import limits_kernel, nan_derivative
from jaxcable.maps.dataset import dataset_from_arrays
from jaxcable.maps.spec import DEFAULT_CHUNK_ITEMS, SweepSpec, derivative_name
from jaxcable.model.robot import PER_CABLE_FIELDS
from jaxcable.parallel import batch_mesh, pad_to

__all__ = ["Plan", "plan", "iter_chunks", "compute", "AT_TARGET", "DEFAULT_CHUNK_ITEMS"]

#: Distance [m] below which a grid point counts as the target itself (no direction towards
#: it): far below any grid spacing, far above the rounding of coordinates (1e-16 m).
AT_TARGET = 1e-9


def plan(spec: SweepSpec, chunk_items: int = DEFAULT_CHUNK_ITEMS) -> Plan:
    r"""Cut the sweep into chunks of at most ``chunk_items`` items (1 along the parameter and
    actuator dimensions; at least one whole innermost row: the innermost geometry dimension is
    never split)."""
    return plan_chunks(spec.shape, len(spec.params) + 1, chunk_items)


def _points(rule: str, arrays, target):
    """Positions and directions ``(..., 3)`` over the geometry block of a chunk."""
    if rule == "line":
        e, s = arrays
        r = target[None, None, :] + s[None, :, None] * e[:, None, :]
        return r, jnp.broadcast_to(-e[:, None, :], r.shape)
    xs, ys, zs = arrays[:3]
    grid = jnp.meshgrid(xs, ys, zs, indexing="ij")
    r = jnp.stack(grid, axis=-1)
    if rule == "towards":
        d = target[None, None, None, :] - r
        # Within AT_TARGET of the target the direction is rounding noise: make it zero, so the
        # point is infeasible (NaN) rather than evaluated along an arbitrary direction.
        close = jnp.sum(d * d, axis=-1, keepdims=True) < AT_TARGET**2
        return r, jnp.where(close, 0.0, d)
    dirs = arrays[3]
    shape = r.shape[:3] + dirs.shape
    d = jnp.broadcast_to(dirs[None, None, None], shape)
    return jnp.broadcast_to(r[:, :, :, None, :], shape), d


@partial(
    jax.jit,
    static_argnames=(
        "rule",
        "param_names",
        "broken",
        "actuator",
        "method",
        "sharding",
        "derivatives",
    ),
)
def _chunk_kernel(
    robot,
    arrays,
    target,
    param_values,
    speed,
    *,
    rule,
    param_names,
    broken,
    actuator,
    method,
    sharding,
    derivatives=(),
):
    r"""Limits over one chunk's geometry block for one set of parameter values; with
    ``derivatives``, also ``d a / d p`` for those parameters (one forward-mode Jacobian: a
    tangent per parameter, robot fields moved for every cable at once)."""
    changes = {}
    for name, value in zip(param_names, param_values, strict=True):
        if name == "speed":
            speed = value
        else:
            changes[name] = value
    if changes:
        robot = _with(robot, changes)
    if derivatives:

        def limits_at(delta):
            moved = {p: getattr(robot, p) + delta[i] for i, p in enumerate(derivatives)}
            sp = moved.pop("speed", speed) if "speed" in derivatives else speed
            rob = _with(robot, moved) if moved else robot
            lo, hi, ok = _limits_block(
                rob, arrays, target, sp, rule, broken, actuator, method, sharding
            )
            # Where infeasible the limits are NaN constants: their derivative is NaN too, not
            # the 0 of the kernels' masking (as accel_limits does it).
            poison = nan_derivative(ok, (rob, sp))
            return (lo + poison, hi + poison), (lo + poison, hi + poison, ok)

        zero = jnp.zeros(len(derivatives), robot.anchors.dtype)
        jac, out = jax.jacfwd(limits_at, has_aux=True)(zero)
        result = {"a_min": out[0], "a_max": out[1], "feasible": out[2]}
        for i, p in enumerate(derivatives):
            result[derivative_name("a_min", p)] = jac[0][..., i]
            result[derivative_name("a_max", p)] = jac[1][..., i]
        return result
    out = _limits_block(robot, arrays, target, speed, rule, broken, actuator, method, sharding)
    return {"a_min": out[0], "a_max": out[1], "feasible": out[2]}


def _with(robot, changes):
    m = robot.n_cables
    return robot.replace(
        **{
            k: (jnp.broadcast_to(v, (m,)) if k in PER_CABLE_FIELDS else v)
            for k, v in changes.items()
        }
    )


def _limits_block(robot, arrays, target, speed, rule, broken, actuator, method, sharding):
    r, d = _points(rule, arrays, target)
    block = r.shape[:-1]
    n = math.prod(block)
    r, d = r.reshape(n, 3), d.reshape(n, 3)
    dn = jnp.sqrt(jnp.sum(d * d, axis=-1, keepdims=True))
    v = speed * d / jnp.where(dn > 0, dn, 1.0)
    if sharding is not None:
        # Pad to a multiple of the device count (repeating a valid sample) and split the batch
        # over the mesh; XLA propagates the sharding through the elementwise kernel.
        size = pad_to(n, sharding.mesh.devices.size)

        def place(x):
            x = jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)]) if size > n else x
            return jax.lax.with_sharding_constraint(x, sharding)

        r, d, v = place(r), place(d), place(v)
    b = None if broken is None else jnp.asarray(broken)
    kernel = partial(limits_kernel, actuator=actuator, method=method)
    out = jax.vmap(lambda r_, d_, v_: kernel(robot, r_, d_, v_, b))(r, d, v)
    return tuple(x[:n].reshape(block) for x in out)


def _batch_sharding(devices):
    devs = jax.local_devices() if devices is None else list(devices)
    if len(devs) < 2:
        return None
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(batch_mesh(devs), PartitionSpec("batch"))


def _pad_first(x: np.ndarray, n: int) -> np.ndarray:
    """Pad the first axis to ``n`` by repeating the last entry (valid inputs, sliced off)."""
    if len(x) == n:
        return x
    return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


def iter_chunks(
    spec: SweepSpec,
    layout: Plan,
    chunks: list[int] | None = None,
    *,
    devices=None,
) -> Iterator[tuple[int, tuple[slice, ...], tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    r"""Evaluate chunks (default: all, in order) and yield ``(k, region, values)``:
    ``values`` maps ``a_min``, ``a_max``, ``feasible`` (and the derivative variables of
    ``spec.derivatives``) to NumPy arrays of the region's shape.

    Every chunk is padded to the full chunk shape, so each variant compiles once; the next
    chunk is dispatched before the current one is copied back, so host work (writing) overlaps
    the device work. Memory is bounded by two chunks.
    """
    chunks = list(range(layout.n_chunks)) if chunks is None else list(chunks)
    n_outer = len(spec.params) + 1
    geo = spec.geometry_arrays()
    robot = jax.tree_util.tree_map(jnp.asarray, spec.robot)
    dtype = robot.anchors.dtype
    target = jnp.asarray(np.zeros(3) if spec.target is None else spec.target, dtype)
    sharding = _batch_sharding(devices)
    names = tuple(p.name for p in spec.params)

    def dispatch(k):
        region = layout.region(k)
        outer, inner = region[:n_outer], region[n_outer:]
        values = tuple(
            jnp.asarray(p.values[s.start], dtype)
            for p, s in zip(spec.params, outer[:-1], strict=True)
        )
        arrays = tuple(
            jnp.asarray(_pad_first(a[s], c), dtype)
            for a, s, c in zip(geo, inner, layout.chunk[n_outer:], strict=True)
        )
        out = _chunk_kernel(
            robot,
            arrays,
            target,
            values,
            jnp.asarray(spec.speed, dtype),
            rule=spec.rule,
            param_names=names,
            broken=spec.broken,
            actuator=bool(spec.actuator[outer[-1].start]),
            method=spec.method,
            sharding=sharding,
            derivatives=tuple(spec.derivatives),
        )
        return k, region, out

    pending = None
    for k in chunks:
        nxt = dispatch(k)
        if pending is not None:
            yield _collect(pending, n_outer)
        pending = nxt
    if pending is not None:
        yield _collect(pending, n_outer)


def _collect(pending, n_outer):
    k, region, out = pending
    inner = tuple(slice(0, s.stop - s.start) for s in region[n_outer:])
    shape = tuple(s.stop - s.start for s in region)
    return k, region, {name: np.asarray(x)[inner].reshape(shape) for name, x in out.items()}


def compute(spec: SweepSpec, chunk_items: int = DEFAULT_CHUNK_ITEMS, *, devices=None):
    r"""Evaluate a whole sweep in memory; returns the labelled :class:`xarray.Dataset` (the
    same layout and attributes as a store written by :func:`jaxcable.runs.run_sweep`)."""
    layout = plan(spec, chunk_items)
    arrays: dict[str, np.ndarray] = {}
    for _, region, values in iter_chunks(spec, layout, devices=devices):
        for name, value in values.items():
            if name not in arrays:
                fill = False if name == "feasible" else np.nan
                arrays[name] = np.full(layout.shape, fill, value.dtype)
            arrays[name][region] = value
    return dataset_from_arrays(spec, chunk_items=chunk_items, **arrays)
