r"""Event-driven work inside a batch: evaluate a function only on the samples that need it.

Under ``jax.vmap`` a ``lax.cond`` runs both branches for every sample, so work that happens at
events (planning a new line, the connecting path, a change of the plant's taut set) would run
at every step of every sample. :func:`masked_map` runs at the batch level instead: it gathers
the samples whose ``mask`` is set into the smallest of a few fixed-size blocks (``tiers``),
evaluates the single-sample function on that block (``jax.vmap``) and scatters the results
back; a step where no sample needs it costs one branch on ``count == 0``. Shapes are static
(one compiled branch per tier), and the whole thing is ``lax.switch`` / gather / scatter, so
``jax.jit``, ``jax.grad`` (reverse and forward mode) and ``jax.vmap`` all go through it (under
an outer ``vmap`` the switch becomes a select: correct, and as slow as plain ``vmap``).

Results are those of ``jax.vmap(fn)`` on the masked samples exactly (same single-sample code);
unmasked samples get ``default``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["masked_map", "default_tiers"]


def default_tiers(batch: int) -> tuple[int, ...]:
    r"""Block sizes for a batch of ``batch`` samples: 8, 64, ... (powers of 8 below the batch)
    and the whole batch. A step with ``count`` events evaluates the smallest block that holds
    them."""
    tiers = []
    size = 8
    while size < batch:
        tiers.append(size)
        size *= 8
    tiers.append(batch)
    return tuple(tiers)


def masked_map(
    fn: Callable[..., Any],
    mask: jax.Array,
    args: Sequence[Any],
    default: Any,
    tiers: Sequence[int] | None = None,
) -> Any:
    r"""``where(mask, vmap(fn)(*args), default)``, computing ``fn`` only for the masked samples.

    Args:
        fn: a single-sample function of ``len(args)`` PyTree arguments.
        mask: ``(B,)`` bool, which samples need ``fn``.
        args: PyTrees whose leaves have the leading batch axis ``B`` (``None`` leaves are not
            allowed; pass unbatched values through a closure).
        default: a PyTree shaped like ``vmap(fn)(*args)``: the result where ``mask`` is False.
        tiers: increasing block sizes, the last one ``B`` (default :func:`default_tiers`).

    Returns:
        A PyTree like ``default``.
    """
    batch = mask.shape[0]
    tiers = tuple(default_tiers(batch) if tiers is None else tiers)
    if not tiers or tiers[-1] != batch or list(tiers) != sorted(set(tiers)):
        raise ValueError(f"tiers: expected increasing sizes ending with the batch {batch}")
    count = jnp.sum(mask.astype(jnp.int32))
    # Masked samples first, in their order (a stable sort of the complement).
    order = jnp.argsort(jnp.logical_not(mask), stable=True)

    def run(size: int):
        def branch(out):
            idx = order[:size]
            live = jnp.arange(size) < count
            sub = jax.tree_util.tree_map(lambda x: x[idx], tuple(args))
            res = jax.vmap(fn)(*sub)

            def put(o, r):
                keep = live.reshape((size,) + (1,) * (r.ndim - 1))
                return o.at[idx].set(jnp.where(keep, r, o[idx]))

            return jax.tree_util.tree_map(put, out, res)

        return branch

    branches = [lambda out: out] + [run(size) for size in tiers]
    # Branch 0: no sample needs fn; branch j: the j-th tier is the smallest that holds count.
    which = jnp.where(count == 0, 0, 1 + jnp.searchsorted(jnp.asarray(tiers), count))
    return jax.lax.switch(which, branches, default)
