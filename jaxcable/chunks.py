r"""Chunk layouts of labelled result grids (sweeps, failure studies): which index region each
chunk covers. Base layer: plain Python and NumPy, used by the engines and by the store."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxcable.errors import InputError

__all__ = ["Plan", "plan_chunks"]


@dataclasses.dataclass(frozen=True)
class Plan:
    r"""A chunk layout: the full ``shape``, the ``chunk`` shape and the C-ordered grid of
    chunks (the last chunk along a dimension may be partial)."""

    shape: tuple[int, ...]
    chunk: tuple[int, ...]

    @property
    def grid(self) -> tuple[int, ...]:
        return tuple(-(-n // c) for n, c in zip(self.shape, self.chunk, strict=True))

    @property
    def n_chunks(self) -> int:
        return math.prod(self.grid)

    @property
    def n_items(self) -> int:
        return math.prod(self.shape)

    def region(self, k: int) -> tuple[slice, ...]:
        """The index region of chunk ``k``."""
        idx = np.unravel_index(k, self.grid)
        return tuple(
            slice(i * c, min((i + 1) * c, n))
            for i, c, n in zip(idx, self.chunk, self.shape, strict=True)
        )

    def items(self, k: int) -> int:
        return math.prod(s.stop - s.start for s in self.region(k))


def plan_chunks(shape: tuple[int, ...], n_outer: int, chunk_items: int) -> Plan:
    r"""Cut ``shape`` into chunks of at most ``chunk_items`` items: 1 along the ``n_outer``
    leading dimensions, then at least one whole innermost row (the innermost dimension is never
    split)."""
    if isinstance(chunk_items, bool) or not isinstance(chunk_items, int) or chunk_items < 1:
        raise InputError(
            f"chunk_items: expected a positive integer, got {chunk_items!r}", field="chunk_items"
        )
    inner_dims = shape[n_outer:]
    chunk = [1] * n_outer
    # The first dimension k whose inner block fits: 1 before it, as many as fit at k, whole
    # dimensions after it.
    for k in range(len(inner_dims)):
        inner = math.prod(inner_dims[k + 1 :])
        if inner <= chunk_items or k == len(inner_dims) - 1:
            chunk += [1] * k + [max(1, min(inner_dims[k], chunk_items // inner))]
            chunk += list(inner_dims[k + 1 :])
            break
    return Plan(shape=tuple(shape), chunk=tuple(chunk))
