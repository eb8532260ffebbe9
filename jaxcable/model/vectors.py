r"""Tiny fixed-size vector helpers written as elementwise chains.

The limit kernels work in "scalar style": a 3-vector is a tuple of three scalars and per-cable
data are tuples with one scalar per cable, unrolled in Python (loops over components and cables,
never over samples). Under ``jax.vmap`` every scalar becomes one contiguous ``(N,)`` array and
the whole kernel fuses into elementwise loops. Measured on XLA:CPU (3 live cables, 10^6
samples): the same arithmetic on ``(k, 3)`` arrays with ``@``, ``jnp.cross``, stacks and
``jnp.max(axis=-1)`` ran ~3x slower (strided access to ``(N, k, 3)`` intermediates).

The ``*3`` functions are the same operations on arrays whose last axis has size 3.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp

Vec = tuple[jax.Array, jax.Array, jax.Array]


def unstack3(x: jax.Array) -> Vec:
    """An array with last axis 3 as a tuple of its components."""
    return (x[..., 0], x[..., 1], x[..., 2])


def vdot(a: Vec, b: Vec) -> jax.Array:
    """Dot product of two tuple vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def vcross(a: Vec, b: Vec) -> Vec:
    """Cross product of two tuple vectors."""
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


@jax.custom_jvp
def safe_sqrt(x: jax.Array) -> jax.Array:
    r"""``sqrt(max(x, 0))`` whose derivative at 0 is 0 (not ``0 * inf = NaN``): for norms of
    vectors that are often exactly zero. A custom JVP, not the double-``where`` idiom
    ``sqrt(where(x > 0, x, 1)) * (x > 0)``: XLA may evaluate the two conditions in different
    fusions with different rounding of ``x`` (FMA contraction), and then returns exactly 1
    for a zero norm (measured in the rollout's force shortfall, 0.3.0)."""
    return jnp.sqrt(jnp.maximum(x, 0.0))


@safe_sqrt.defjvp
def _safe_sqrt_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    y = safe_sqrt(x)
    pos = y > 0
    return y, jnp.where(pos, t / (2.0 * jnp.where(pos, y, 1.0)), 0.0)


def vnorm(a: Vec) -> jax.Array:
    """Euclidean norm of a tuple vector with a finite gradient at zero (:func:`safe_sqrt`)."""
    return safe_sqrt(vdot(a, a))


def dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """``sum(a * b, -1)`` for a last axis of size 3, unrolled."""
    return vdot(unstack3(a), unstack3(b))


def cross3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cross product along the last axis, unrolled."""
    return jnp.stack(vcross(unstack3(a), unstack3(b)), axis=-1)


def norm3(x: jax.Array) -> jax.Array:
    """Euclidean norm over a last axis of size 3 with a finite gradient at zero."""
    return vnorm(unstack3(x))


def chain(op, xs: Sequence[jax.Array]) -> jax.Array:
    """Reduce a list of arrays with the elementwise ``op``, pairwise (a balanced tree: depth
    log2(n); a linear chain of 64 rows made XLA compile the gradient ~10x slower)."""
    xs = list(xs)
    while len(xs) > 1:
        xs = [op(xs[i], xs[i + 1]) if i + 1 < len(xs) else xs[i] for i in range(0, len(xs), 2)]
    return xs[0]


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
    return chain(op, [x[..., i] for i in range(n)])


def rsum(x: jax.Array) -> jax.Array:
    """Sum over a small, static last axis, unrolled (elementwise under ``jax.vmap``)."""
    return reduce_last(jnp.add, x)


def rmax(x: jax.Array) -> jax.Array:
    """Maximum over a small last axis, unrolled (a reduction over a minor axis of 4 took
    ~90 us per call for 1024 samples on XLA:CPU's YNN kernels; the unrolled chain fuses)."""
    return reduce_last(jnp.maximum, x)


def rmin(x: jax.Array) -> jax.Array:
    """Minimum over a small last axis, unrolled."""
    return reduce_last(jnp.minimum, x)


def rany(x: jax.Array) -> jax.Array:
    """Logical or over a small last axis, unrolled."""
    return reduce_last(jnp.logical_or, x)


def rnanmax(x: jax.Array) -> jax.Array:
    """Maximum ignoring NaN over a small last axis, unrolled (NaN if all are NaN)."""
    return chain(jnp.fmax, [x[..., i] for i in range(x.shape[-1])])


def rnanmin(x: jax.Array) -> jax.Array:
    """Minimum ignoring NaN over a small last axis, unrolled (NaN if all are NaN)."""
    return chain(jnp.fmin, [x[..., i] for i in range(x.shape[-1])])


def select_live(xs: Sequence, broken: jax.Array | None) -> list:
    r"""Drop entry ``broken`` from a list of ``m`` per-cable pytrees (-> ``m - 1`` entries).

    ``broken`` may be traced; entry ``j`` of the result is ``xs[j + 1]`` if ``j >= broken``
    else ``xs[j]``, a select per leaf (no gather). None returns the list unchanged.
    """
    if broken is None:
        return list(xs)
    return [
        jax.tree_util.tree_map(lambda a, b, j=j: jnp.where(j >= broken, b, a), xs[j], xs[j + 1])
        for j in range(len(xs) - 1)
    ]


def insert_live(xs: Sequence, broken: jax.Array, fill) -> list:
    r"""The inverse of :func:`select_live`: ``m - 1`` live entries back to ``m`` per-cable
    entries, ``fill`` at ``broken`` (traced), a select per entry (no scatter)."""
    n = len(xs)
    out = []
    for c in range(n + 1):
        here = xs[c] if c < n else fill  # entry c of the live list (c < broken)
        before = xs[c - 1] if c > 0 else fill  # entry c - 1 (c > broken)
        out.append(jnp.where(c == broken, fill, jnp.where(c < broken, here, before)))
    return out


def pairs(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    r"""``(x[..., i], x[..., j])`` for every pair ``i < j`` of the last axis, in the order of
    ``numpy.triu_indices(n, 1)``, from static slices (a gather with constant indices is a
    gather kernel on XLA:CPU; slices and their concatenation fuse into the consumer)."""
    n = x.shape[-1]
    lead = x.shape[:-1]
    xi = jnp.concatenate(
        [jnp.broadcast_to(x[..., k : k + 1], lead + (n - 1 - k,)) for k in range(n - 1)], axis=-1
    )
    xj = jnp.concatenate([x[..., k + 1 :] for k in range(n - 1)], axis=-1)
    return xi, xj


def vsum(xs):
    """The sum of a short list of arrays, unrolled (elementwise adds)."""
    return functools.reduce(jnp.add, xs)


def mdot(a: jax.Array, b: jax.Array) -> jax.Array:
    r"""``sum(a * b, -1)`` over a small, static last axis, unrolled: elementwise under
    ``jax.vmap`` (``a @ b`` on batched tiny arrays becomes a batched GEMM call per op on
    XLA:CPU, which dominated the batched rollout: ~50 of them per control step)."""
    return vsum([a[..., i] * b[..., i] for i in range(a.shape[-1])])


def matvec(mat: jax.Array, x: jax.Array) -> jax.Array:
    r"""``mat @ x`` for ``mat (..., p, n)`` and ``x (..., n)``, unrolled over ``n``."""
    return vsum([mat[..., :, i] * x[..., None, i] for i in range(mat.shape[-1])])


def vecmat(x: jax.Array, mat: jax.Array) -> jax.Array:
    r"""``x @ mat`` for ``x (..., p)`` and ``mat (..., p, n)``, unrolled over ``p``."""
    return vsum([x[..., i, None] * mat[..., i, :] for i in range(mat.shape[-2])])


def weighted_gram(w: jax.Array, u: jax.Array) -> jax.Array:
    r"""``sum_l w_l u_l u_l^T`` for ``w (m,)`` and rows ``u (m, 3)``: a ``(3, 3)`` matrix,
    unrolled over the cables (six distinct entries)."""
    e = {}
    for i in range(3):
        for j in range(i, 3):
            e[i, j] = e[j, i] = mdot(w, u[..., :, i] * u[..., :, j])
    return jnp.stack([jnp.stack([e[i, j] for j in range(3)], axis=-1) for i in range(3)], axis=-2)


def solve3(mat, rhs):
    """``mat^-1 rhs`` for ``(..., 3, 3)`` and ``(..., 3)`` by the adjugate (elementwise, fused)."""
    a, b, c = mat[..., 0, 0], mat[..., 0, 1], mat[..., 0, 2]
    d, e, f = mat[..., 1, 0], mat[..., 1, 1], mat[..., 1, 2]
    g, h, i = mat[..., 2, 0], mat[..., 2, 1], mat[..., 2, 2]
    co = [e * i - f * h, -(d * i - f * g), d * h - e * g]
    det = a * co[0] + b * co[1] + c * co[2]
    adj = [
        [co[0], -(b * i - c * h), b * f - c * e],
        [co[1], a * i - c * g, -(a * f - c * d)],
        [co[2], -(a * h - b * g), a * e - b * d],
    ]
    x, y, z = rhs[..., 0], rhs[..., 1], rhs[..., 2]
    out = [(row[0] * x + row[1] * y + row[2] * z) / det for row in adj]
    return jnp.stack(out, axis=-1)
