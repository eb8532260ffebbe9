r"""Resumable, chunk-by-chunk Zarr stores of sweeps.

A store written by :func:`run_sweep` is an ordinary Zarr (v3) group that
``xarray.open_dataset(path, engine="zarr")`` reads (or :func:`open_sweep`): data variables
``a_min``, ``a_max`` [m/s^2] and ``feasible``, coordinates in SI units, and attributes with
the robot, the sweep file's text, the package version and a fingerprint of the sweep. Zarr
chunks are the sweep's chunks, so each chunk is written exactly once, and a ``chunk_done``
variable (dimension ``chunk``) records which are complete: it is set after a chunk's data is
written, so an interrupted sweep, run again, resumes at the first chunk not marked done and the
finished store is identical to one written in a single run.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np

from jaxcable.chunks import Plan
from jaxcable.errors import StoreError
from jaxcable.maps.dataset import FORMAT, VARS, attributes, coords
from jaxcable.maps.engine import DEFAULT_CHUNK_ITEMS, iter_chunks, plan
from jaxcable.maps.spec import SweepSpec

__all__ = [
    "SweepReport",
    "StoreError",
    "run_sweep",
    "open_sweep",
]


@dataclasses.dataclass(frozen=True)
class SweepReport:
    """What :func:`run_sweep` did: chunks computed now and already present, items, timings."""

    path: str
    n_chunks: int
    computed: int
    skipped: int
    items: int
    seconds: float

    @property
    def rate(self) -> float:
        return self.items / self.seconds if self.seconds > 0 else float("nan")


def _json_attrs(attrs: dict) -> dict:
    return json.loads(json.dumps(attrs))


def _create(path: Path, spec: SweepSpec, layout: Plan):
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=3)
    group.attrs.update(_json_attrs(attributes(spec, layout)))
    coord_names = []
    for name, (dims, values, attrs) in coords(spec).items():
        values = np.asarray(values)
        arr = group.create_array(
            name,
            shape=values.shape,
            dtype=values.dtype,
            dimension_names=list(dims),
            attributes=attrs,
        )
        arr[...] = values
        if name not in dims:
            coord_names.append(name)
    for name, (long_name, units) in VARS.items():
        is_bool = name == "feasible"
        attrs = {"long_name": long_name, "units": units}
        if coord_names:
            attrs["coordinates"] = " ".join(coord_names)
        group.create_array(
            name,
            shape=layout.shape,
            chunks=layout.chunk,
            dtype=bool if is_bool else spec.dtype,
            fill_value=False if is_bool else np.nan,
            dimension_names=list(spec.dims),
            attributes=attrs,
        )
    done = group.create_array(
        "chunk_done",
        shape=(layout.n_chunks,),
        chunks=(1,),
        dtype=bool,
        fill_value=False,
        dimension_names=["chunk"],
        attributes={"long_name": "chunk written completely (resume record)"},
    )
    return group, done


def _is_store(path: Path) -> bool:
    return (path / "zarr.json").is_file()


def _open_existing(path: Path, spec: SweepSpec):
    """The existing group if it holds this sweep; raise :class:`StoreError` otherwise."""
    import zarr

    try:
        group = zarr.open_group(str(path), mode="r+")
        attrs = dict(group.attrs)
    except Exception as err:  # noqa: BLE001 - any unreadable store is refused the same way
        raise StoreError(
            f"{path}: exists but is not a readable Zarr store ({err})",
            fix="choose another path",
            cli_fix="choose another --out",
        ) from None
    if attrs.get("format") != FORMAT or "chunk_done" not in group:
        raise StoreError(
            f"{path}: exists and is not a jaxcable sweep store",
            fix="choose another path",
            cli_fix="choose another --out",
        )
    if attrs.get("fingerprint") != spec.fingerprint():
        raise StoreError(
            f"{path}: holds a different sweep ('{attrs.get('sweep_name')}' from "
            f"{attrs.get('sweep_source') or 'Python'}): the robot, grid or variant differ",
            fix="choose another path or pass overwrite=True to replace it",
            cli_fix="choose another --out or pass --overwrite to replace it",
        )
    return group


def run_sweep(
    spec: SweepSpec,
    path: str | Path,
    *,
    chunk_items: int = DEFAULT_CHUNK_ITEMS,
    overwrite: bool = False,
    progress: bool = True,
    devices=None,
) -> SweepReport:
    r"""Evaluate a sweep into the Zarr store ``path``, chunk by chunk, resuming if the store
    already holds part of the same sweep.

    Args:
        spec: the sweep.
        path: the store directory (created, with its parents).
        chunk_items: items per chunk for a new store (a resumed store keeps its own chunks).
        overwrite: replace a store of a different sweep (never needed to resume).
        progress: show a progress bar (items per second and time left) on stderr.
        devices: JAX devices to shard over (default: all local devices).

    Raises:
        StoreError: ``path`` exists and holds something else (a different sweep, not a store).
    """
    from tqdm.auto import tqdm

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if path.exists() and overwrite:
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    if path.exists():
        if not _is_store(path) and path.is_dir() and not any(path.iterdir()):
            path.rmdir()  # an empty directory is nothing to lose
    if path.exists():
        group = _open_existing(path, spec)
        layout = Plan(shape=spec.shape, chunk=tuple(group.attrs["chunk_shape"]))
        done_arr = group["chunk_done"]
        done = np.asarray(done_arr[...], bool)
    else:
        layout = plan(spec, chunk_items)
        group, done_arr = _create(path, spec, layout)
        done = np.zeros(layout.n_chunks, bool)
    todo = [int(k) for k in np.flatnonzero(~done)]
    arrays = {name: group[name] for name in VARS}
    skipped_items = sum(layout.items(int(k)) for k in np.flatnonzero(done))
    bar = tqdm(
        total=layout.n_items,
        initial=skipped_items,
        unit="pair",
        unit_scale=True,
        desc=spec.name,
        disable=not progress or not todo,
        smoothing=0.1,
    )
    computed = 0
    try:
        for k, region, (lo, hi, ok) in iter_chunks(spec, layout, todo, devices=devices):
            arrays["a_min"][region] = lo
            arrays["a_max"][region] = hi
            arrays["feasible"][region] = ok
            done_arr[k] = True  # only after the chunk's data is on disk
            computed += 1
            bar.update(lo.size)
    finally:
        bar.close()
    return SweepReport(
        path=str(path),
        n_chunks=layout.n_chunks,
        computed=computed,
        skipped=layout.n_chunks - len(todo),
        items=sum(layout.items(k) for k in todo),
        seconds=time.perf_counter() - t0,
    )


def open_sweep(path: str | Path, *, require_complete: bool = True):
    r"""Open a sweep store as an :class:`xarray.Dataset` (lazy; without ``chunk_done``).

    Raises:
        StoreError: not a jaxcable sweep store, or (``require_complete``) chunks are missing.
    """
    import xarray as xr

    path = Path(path)
    if not _is_store(path):
        raise StoreError(
            f"{path}: not a jaxcable store",
            fix="write one with jaxcable.io.run_sweep(spec, path)",
            cli_fix=f"write one with `jaxcable sweep CONFIG --out {path}`",
        )
    ds = xr.open_dataset(path, engine="zarr", consolidated=False)
    if ds.attrs.get("format") != FORMAT:
        raise StoreError(f"{path}: not a jaxcable sweep store (format {ds.attrs.get('format')})")
    done = ds["chunk_done"].values
    if require_complete and not done.all():
        raise StoreError(
            f"{path}: incomplete sweep ({int(done.sum())} of {done.size} chunks)",
            fix="run the same run_sweep call again to finish it",
            cli_fix="run the same `jaxcable sweep` command again to finish it",
        )
    return ds.drop_vars("chunk_done")
