r"""Layouts of labelled, chunked results (sweeps, failure studies): which index region each
chunk covers (:class:`Plan`), and what a result holds (:class:`ResultLayout`: variables,
coordinates, attributes). Base layer: plain Python and NumPy, used by the engines, which build
the layouts, and by the store (:mod:`jaxcable.io.store`), which writes them."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from typing import Any

import numpy as np

from jaxcable.errors import InputError

__all__ = [
    "Axis",
    "Plan",
    "plan_chunks",
    "work_units",
    "Variable",
    "ResultLayout",
    "encode_attrs",
    "decode_attr",
    "array_hasher",
]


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


def work_units(plan: Plan, todo, per_unit: int) -> list[list[int]]:
    r"""The chunks ``todo`` (in their order) as units of work of at most ``per_unit`` chunks
    each, the chunks of a unit in one row of the plan (the same index on every dimension but
    the last), so that a source may compute a unit as one batch (a failure study: one rollout
    batch of ``per_unit`` chunks' states). Chunks stay the unit of storage and of resuming."""
    if isinstance(per_unit, bool) or not isinstance(per_unit, int) or per_unit < 1:
        raise InputError(
            f"per_unit: expected a positive integer, got {per_unit!r}", field="per_unit"
        )
    row = plan.grid[-1]
    units: list[list[int]] = []
    for k in todo:
        k = int(k)
        if units and len(units[-1]) < per_unit and units[-1][0] // row == k // row:
            units[-1].append(k)
        else:
            units.append([k])
    return units


# --------------------------------------------------------------------------- labelled results


@dataclasses.dataclass(frozen=True)
class Axis:
    """A labelled 1-D coordinate: ``name``, ``values`` (float array) and ``units``."""

    name: str
    values: np.ndarray
    units: str

    def __post_init__(self):
        vals = np.asarray(self.values, dtype=float)
        if vals.ndim != 1 or vals.size == 0:
            raise InputError(
                f"{self.name}: expected a non-empty 1-D array, got {vals.shape}", field=self.name
            )
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{self.name}: values must be finite", field=self.name)
        object.__setattr__(self, "values", vals)


@dataclasses.dataclass(frozen=True)
class Variable:
    r"""A chunked data variable of a result: its dimensions (the layout's, in order), dtype,
    fill value (what a chunk not yet computed reads as) and attributes (``units``,
    ``long_name``)."""

    dtype: np.dtype
    fill: Any
    attrs: dict


@dataclasses.dataclass(frozen=True)
class ResultLayout:
    r"""Everything a store needs to hold one result kind (a sweep, a failure study): the
    ``format`` tag (``"jaxcable-sweep/1"``), a ``fingerprint`` of what determines the values
    (a store of another fingerprint is never resumed), the dimension names and chunk
    :class:`Plan`, the chunked data ``variables`` over all dimensions, the ``coords``
    (name -> ``(dims, values, attrs)``) and the global ``attrs`` (any JSON-able values; see
    :func:`encode_attrs`)."""

    format: str
    fingerprint: str
    dims: tuple[str, ...]
    plan: Plan
    variables: dict[str, Variable]
    coords: dict[str, tuple[tuple[str, ...], np.ndarray, dict]]
    attrs: dict

    def empty(self) -> dict[str, np.ndarray]:
        """Full arrays of the fill values (for in-memory results)."""
        return {
            name: np.full(self.plan.shape, var.fill, var.dtype)
            for name, var in self.variables.items()
        }

    def dataset(self, arrays: dict[str, np.ndarray]):
        r"""An in-memory :class:`xarray.Dataset` of full result ``arrays`` (the layout a store
        of this result reads as)."""
        import xarray as xr

        coords = {k: xr.Variable(d, v, attrs=a) for k, (d, v, a) in self.coords.items()}
        data = {
            name: xr.Variable(self.dims, arrays[name], attrs=var.attrs)
            for name, var in self.variables.items()
        }
        return xr.Dataset(data, coords=coords, attrs=encode_attrs(self.all_attrs()))

    def all_attrs(self) -> dict:
        return {
            **self.attrs,
            "format": self.format,
            "fingerprint": self.fingerprint,
            "chunk_shape": list(self.plan.chunk),
        }


def encode_attrs(attrs: dict) -> dict:
    r"""Attributes that netCDF (and every Zarr reader) can hold: strings and numbers stay,
    booleans become 0/1, None becomes ``""``, and lists and dicts become JSON strings (decode
    them with :func:`decode_attr`)."""
    import json

    out = {}
    for key, value in attrs.items():
        if isinstance(value, bool | np.bool_):
            out[key] = int(value)
        elif value is None:
            out[key] = ""
        elif isinstance(value, str | int | float | np.integer | np.floating):
            out[key] = value.item() if isinstance(value, np.generic) else value
        else:
            out[key] = json.dumps(
                np.asarray(value).tolist() if isinstance(value, np.ndarray) else value
            )
    return out


def decode_attr(attrs: dict, key: str) -> Any:
    r"""An attribute written by :func:`encode_attrs` (JSON strings decoded back)."""
    import json

    value = attrs[key]
    if isinstance(value, str) and value[:1] in ("{", "["):
        return json.loads(value)
    return value


def array_hasher():
    """``(h, add)``: a SHA-256 and a function feeding it an array's float64 bytes (the
    fingerprints of results: everything that determines the numbers)."""
    h = hashlib.sha256()

    def add(x) -> None:
        h.update(np.ascontiguousarray(np.asarray(x, dtype=float)).tobytes())

    return h, add
