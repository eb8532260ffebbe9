r"""Tiny fixed-size vector helpers written as elementwise chains.

Under ``jax.vmap`` a 3-vector dot product written as ``a @ b`` becomes a batched
``dot_general`` and ``jnp.max(x, axis=-1)`` over a short axis a row reduction; XLA:CPU runs
both far slower than the same arithmetic spelled out component by component, which fuses into
one elementwise loop over the batch (measured: the 3-live limit kernel ran ~2x faster). The
loops below are over vector components and rows, never over samples.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """``sum(a * b, -1)`` for a last axis of size 3, unrolled."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cross product along the last axis, unrolled."""
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def norm3(x: jax.Array) -> jax.Array:
    """Euclidean norm over a last axis of size 3 with a finite gradient at zero."""
    sq = dot3(x, x)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


#: Longest axis reduced by an unrolled chain; longer ones use XLA's reduction (an unrolled chain
#: of hundreds of rows, differentiated, made compile times and memory explode).
CHAIN_MAX = 64

_REDUCERS = {
    jnp.maximum: jnp.max,
    jnp.minimum: jnp.min,
    jnp.logical_and: jnp.all,
    jnp.logical_or: jnp.any,
    jnp.add: jnp.sum,
}


def reduce_last(op, x: jax.Array) -> jax.Array:
    """Reduce the (small, static) last axis by a chain of elementwise ``op`` (one of
    maximum, minimum, logical_and, logical_or, add)."""
    n = x.shape[-1]
    if n > CHAIN_MAX:
        return _REDUCERS[op](x, axis=-1)
    return functools.reduce(op, [x[..., i] for i in range(n)])


def select_live(x: jax.Array, broken: jax.Array | None) -> jax.Array:
    r"""Drop entry ``broken`` along axis 0 of ``x`` (``(m, ...)`` -> ``(m - 1, ...)``).

    ``broken`` may be traced; entry ``j`` of the result is ``x[j + 1]`` if ``j >= broken``
    else ``x[j]``, built from static slices and a select (no gather). None returns ``x``.
    """
    if broken is None:
        return x
    m = x.shape[0]
    j = jnp.arange(m - 1).reshape((m - 1,) + (1,) * (x.ndim - 1))
    return jnp.where(j >= broken, x[1:], x[:-1])
