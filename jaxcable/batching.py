r"""Event-driven work inside a batch: evaluate a function only on the samples that need it.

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

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["masked_map", "default_block"]

#: Samples per block of :func:`masked_map`: large enough that a step with many events (a
#: batch whose failures share one time) takes few blocks, small enough that a step with one
#: event wastes little. Measured on the batch rollout (1024 samples, XLA:CPU): 64 ran as fast as
#: blocks of 8 and 64 compiled side by side, at a third of the compile time.
BLOCK = 8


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
    rank = jnp.cumsum(mask.astype(jnp.int32)) - 1  # position of each masked sample among them

    def run_block(g, out):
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
        if n_blocks == 1:
            return run_block(0, out)

        def body(out, g):
            return jax.lax.cond(g * size < count, lambda o: run_block(g, o), lambda o: o, out), None

        return jax.lax.scan(body, out, jnp.arange(n_blocks))[0]

    return jax.lax.cond(count > 0, run, lambda o: o, default)
