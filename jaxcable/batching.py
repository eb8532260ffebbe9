r"""Batching helpers: work tile by tile, and event-driven work inside a batch.

:func:`tiled_vmap` is ``jax.vmap`` over a large batch of elementwise work, computed in tiles of
a few thousand samples (a loop over fixed-size tiles) so that the kernel's intermediates stay
in cache instead of making one pass over memory each.

Event-driven work: evaluate a function only on the samples that need it.

Under ``jax.vmap`` a ``lax.cond`` runs both branches for every sample, so work that happens at
events (planning a new line, the connecting path, a change of the plant's taut set) would run
at every step of every sample. :func:`masked_map` runs at the batch level instead: it gathers
the samples whose ``mask`` is set into blocks of ``block`` samples, evaluates the
single-sample function on each block that holds one (``jax.vmap``) and scatters the results
back; a step where no sample needs it costs one branch on ``count == 0``. Shapes are static and
the function is compiled once (a ``lax.scan`` over the blocks, each behind a ``lax.cond``), so
``jax.jit``, ``jax.grad`` (reverse and forward mode) and ``jax.vmap`` all go through it (under
an outer ``vmap`` the conditions become selects: correct, and as slow as plain ``vmap``).

Results are those of ``jax.vmap(fn)`` on the masked samples exactly (same single-sample code);
unmasked samples get ``default``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["masked_map", "default_block", "tiled_vmap", "TILE", "computed_once"]

#: Samples per block of :func:`masked_map`: large enough that a step with many events (a
#: batch whose failures share one time) takes few blocks, small enough that a step with one
#: event wastes little. Measured on the batch rollout (1024 samples, XLA:CPU): 64 ran as fast as
#: blocks of 8 and 64 compiled side by side, at a third of the compile time.
BLOCK = 8


#: Samples per tile of :func:`tiled_vmap`, at most. XLA:CPU splits an elementwise kernel such as
#: the limits' into dozens of loops (one per divide or square root with several users), each
#: writing a whole ``(n,)`` array: over 10^6 samples those are passes over memory. In tiles of
#: ~5,000 the same loops stay in cache: 3x the pairs/s of the 3-live limits kernel on this
#: project's 2-core machine (``benchmarks/limits.py``; tiles of 2,000-12,000 within noise of
#: each other, 4,096 and 8,192 slower: power-of-two buffers contend for the same cache sets).
TILE = 5000


def tiled_vmap(fn: Callable[..., Any], args: Sequence[jax.Array], tile: int | None = None) -> Any:
    r"""``jax.vmap(fn)(*args)``, computed in tiles of at most ``tile`` samples.

    The batch of ``n`` samples is cut into ``k = ceil(n / tile)`` tiles of one size,
    ``ceil(n / k)``; the last tile ends at ``n`` and may overlap the one before it (those
    samples are computed twice, identically, and written once more). A ``lax.fori_loop`` runs
    the tiles, so the vmapped kernel is compiled once; a batch of at most ``tile`` samples is
    plain ``jax.vmap``. Results equal ``jax.vmap(fn)(*args)`` up to the rounding of a kernel
    compiled for another shape (XLA may contract other operations into FMAs); ``jax.jit``,
    ``jax.grad``, ``jax.jvp`` and ``jax.vmap`` go through the loop.

    Args:
        fn: a single-sample function of ``len(args)`` arrays.
        args: arrays with the batch on their leading axis, all of one length ``n`` (close over
            unbatched values).
        tile: the largest tile (default :data:`TILE`).
    """
    size = TILE if tile is None else int(tile)
    if size < 1:
        raise ValueError(f"tile: expected a positive number of samples, got {tile}")
    n = args[0].shape[0]
    batched = jax.vmap(fn)
    if n <= size:
        return batched(*args)
    k = -(-n // size)
    size = -(-n // k)
    shapes = jax.eval_shape(
        batched, *(jax.ShapeDtypeStruct((size,) + x.shape[1:], x.dtype) for x in args)
    )
    init = jax.tree_util.tree_map(lambda s: jnp.zeros((n,) + s.shape[1:], s.dtype), shapes)

    def step(i, out):
        start = jnp.minimum(i * size, n - size)
        res = batched(*(jax.lax.dynamic_slice_in_dim(x, start, size) for x in args))
        return jax.tree_util.tree_map(
            lambda o, r: jax.lax.dynamic_update_slice_in_dim(o, r, start, 0), out, res
        )

    return jax.lax.fori_loop(0, k, step, init)


def computed_once(tree: Any, live: jax.Array) -> Any:
    r"""``tree`` itself, computed once into buffers: the result of a ``lax.cond`` on ``live``, a
    traced boolean scalar that is True wherever this is called but that XLA cannot fold (the
    other branch gives zeros and never runs).

    XLA:CPU fuses a cheap elementwise value into each of its consumers and computes it again
    there: no buffer is written for it. A stage output read by several later stages is then
    computed again in each, from all of its inputs: in the batch rollout, the command's
    tension distribution and motor torques (eq. 7) were computed again inside the metric
    update's row stacks (their largest kernels, ~14 % of a step's samples) and the plant's
    substeps. A branch's results are buffers, so the consumers read them.
    ``jax.lax.optimization_barrier`` does not do this on XLA:CPU (its barriers are removed
    before fusion). Values and derivatives are those of ``tree`` (under ``jax.vmap`` with
    ``live`` unbatched the branch stays a branch)."""
    return jax.lax.cond(
        live, lambda t: t, lambda t: jax.tree_util.tree_map(jnp.zeros_like, t), tree
    )


def default_block(batch: int) -> int:
    """The block size for a batch of ``batch`` samples: :data:`BLOCK`, or the batch if smaller."""
    return min(BLOCK, batch)


def masked_map(
    fn: Callable[..., Any],
    mask: jax.Array,
    args: Sequence[Any],
    default: Any,
    block: int | None = None,
    axis: int = 0,
) -> Any:
    r"""``where(mask, vmap(fn)(*args), default)``, computing ``fn`` only for the masked samples.

    Args:
        fn: a single-sample function of ``len(args)`` PyTree arguments.
        mask: ``(B,)`` bool, which samples need ``fn``.
        args: PyTrees whose leaves have the batch axis ``axis`` of size ``B`` (pass unbatched
            values through a closure).
        default: a PyTree shaped like ``vmap(fn)(*args)``: the result where ``mask`` is False.
        block: samples per block (default :func:`default_block`).
        axis: the batch axis of every leaf: 0 or -1 (the same for ``args``, ``default`` and
            the result).

    Returns:
        A PyTree like ``default``.
    """
    if axis not in (0, -1):
        raise ValueError(f"axis: expected 0 or -1, got {axis}")
    batch = mask.shape[0]
    size = default_block(batch) if block is None else int(block)
    if not 1 <= size <= batch:
        raise ValueError(f"block: expected a size in [1, {batch}], got {block}")
    n_blocks = -(-batch // size)
    count = jnp.sum(mask.astype(jnp.int32))

    def run_block(g, out, rank):
        # The masked samples of rank [g size, (g + 1) size), in order, in ``size`` slots (a
        # prefix sum, not a sort); unused slots hold ``batch``, which the gather clamps and
        # the scatter drops, so every slot that writes back is a distinct masked sample.
        first = g * size
        slot = jnp.where(mask & (rank >= first) & (rank < first + size), rank - first, size)
        idx = (
            jnp.full(size, batch, jnp.int32)
            .at[slot]
            .set(jnp.arange(batch, dtype=jnp.int32), mode="drop")
        )
        sub = jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=axis, mode="clip"), args)
        res = jax.vmap(fn, in_axes=axis, out_axes=axis)(*sub)
        if axis == 0:
            return jax.tree_util.tree_map(lambda o, r: o.at[idx].set(r, mode="drop"), out, res)
        return jax.tree_util.tree_map(lambda o, r: o.at[..., idx].set(r, mode="drop"), out, res)

    def run(out):
        # The position of each masked sample among them: computed only where some sample is
        # masked (a prefix sum is a few kernels, and most steps of a rollout have no event).
        rank = jnp.cumsum(mask.astype(jnp.int32)) - 1
        if n_blocks == 1:
            return run_block(0, out, rank)

        def block(out, g):
            return jax.lax.cond(
                g * size < count, lambda o: run_block(g, o, rank), lambda o: o, out
            ), None

        # The blocks in groups of ~sqrt(n_blocks), each group behind its own cond: a step with
        # a few events visits ~2 sqrt(n_blocks) blocks, not all of them (a scan's empty
        # iteration is a few kernels too: 128 of them at every planning pass of a batch of
        # 1024 were a fifth of a rollout). A while loop would stop at the last, but it has
        # no reverse-mode derivative.
        groups = math.isqrt(n_blocks - 1) + 1
        per = -(-n_blocks // groups)

        def group(out, h):
            first = h * per
            return jax.lax.cond(
                first * size < count,
                lambda o: jax.lax.scan(block, o, first + jnp.arange(per))[0],
                lambda o: o,
                out,
            ), None

        return jax.lax.scan(group, out, jnp.arange(groups))[0]

    return jax.lax.cond(count > 0, run, lambda o: o, default)
