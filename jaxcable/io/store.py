r"""Chunked, resumable Zarr stores, one machinery for every result kind.

A store is an ordinary Zarr (v3) group that ``xarray.open_dataset(path, engine="zarr")``
reads with no warning: its variables, coordinates and attributes are those of the result's
:class:`~jaxcable.chunks.ResultLayout` (nested attributes as JSON strings, so that
``ds.to_netcdf()`` works too). How it is written:

* **Chunk by chunk.** Zarr chunks are the result's chunks, so each is written exactly once;
  a resume record (``_jaxcable/chunk_done``, a sub-group that the dataset view does not show)
  is set after a chunk's data is on disk. Killed at any moment, the same call resumes at the
  first chunk not recorded, and the finished store is identical to one written in one run.
* **Verified on resume.** A chunk recorded as done whose data files are missing (deleted,
  or never flushed) is computed again, not trusted.
* **Consolidated when finished**, so that readers open it in one request and without warning.
* **Nothing else is ever overwritten.** A path that exists must be a store of the same result
  (resumed), an empty directory, or, with ``overwrite=True``, a jaxcable store (recognised by
  its own metadata, and holding nothing but its own arrays); any other file or folder is
  refused, before any work starts (:func:`check_output`).

:func:`run_sweep` / :func:`open_sweep` and :func:`run_study` / :func:`open_study` are the
entry points of sweeps and failure studies, on the generic :func:`run_result` /
:func:`open_result`; single rollouts are written by :func:`write_dataset`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

from jaxcable.chunks import Plan, ResultLayout, decode_attr, encode_attrs
from jaxcable.errors import StoreError
from jaxcable.maps.dataset import FORMAT as SWEEP_FORMAT
from jaxcable.maps.dataset import sweep_layout
from jaxcable.maps.engine import DEFAULT_CHUNK_ITEMS, iter_chunks
from jaxcable.maps.spec import SweepSpec
from jaxcable.studies.engine import FORMAT as STUDY_FORMAT
from jaxcable.studies.engine import iter_study_chunks, study_layout
from jaxcable.studies.spec import DEFAULT_CHUNK_STATES, StudySpec

__all__ = [
    "StoreReport",
    "SweepReport",
    "check_output",
    "is_store",
    "store_format",
    "run_result",
    "open_result",
    "write_dataset",
    "run_sweep",
    "open_sweep",
    "run_study",
    "open_study",
    "decode_planning",
    "write_trajectories",
    "PROGRESS_GROUP",
]

#: The sub-group holding the resume record (hidden from the dataset view).
PROGRESS_GROUP = "_jaxcable"
_PREFIX = "jaxcable-"


@dataclasses.dataclass(frozen=True)
class StoreReport:
    """What a run did: chunks computed now, already present (and verified), repaired (recorded
    as done, data missing, computed again), items and seconds."""

    path: str
    n_chunks: int
    computed: int
    skipped: int
    items: int
    seconds: float
    repaired: int = 0

    @property
    def rate(self) -> float:
        return self.items / self.seconds if self.seconds > 0 else float("nan")


#: Kept for 0.1 callers: the report of :func:`run_sweep`.
SweepReport = StoreReport


def _fix(what: str) -> tuple[str, str]:
    return (f"choose another path{what}", f"choose another --out{what}")


def store_format(path: str | Path) -> str | None:
    """The jaxcable format tag of the store at ``path`` (``"jaxcable-sweep/1"``), or None if
    ``path`` is not a jaxcable store (not a directory, no Zarr group, a foreign group)."""
    meta = Path(path) / "zarr.json"
    try:
        data = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    fmt = data.get("attributes", {}).get("format") if isinstance(data, dict) else None
    return fmt if isinstance(fmt, str) and fmt.startswith(_PREFIX) else None


def is_store(path: str | Path) -> bool:
    """Whether ``path`` holds a jaxcable store (recognised by its own metadata)."""
    return store_format(path) is not None


def _foreign_entries(path: Path) -> list[str]:
    """Entries of a store directory that are not its own (Zarr metadata, arrays, groups)."""
    foreign = []
    for entry in path.iterdir():
        if entry.name == "zarr.json":
            continue
        if entry.is_dir() and (entry / "zarr.json").is_file():
            continue
        foreign.append(entry.name)
    return sorted(foreign)


def check_output(path: str | Path, *, overwrite: bool = False, expect: str | None = None):
    r"""Check before any work that ``path`` can receive a store; raise
    :class:`~jaxcable.errors.StoreError` naming the problem and the fix otherwise.

    Returns ``"new"`` (nothing there, or an empty directory), ``"resume"`` (a jaxcable store
    of format ``expect``: the caller checks its fingerprint) or ``"replace"`` (a jaxcable store
    that ``overwrite`` allows to replace). A file, a folder that is not a jaxcable store, or a
    store with foreign files in it is refused, ``overwrite`` or not; so is a location whose
    parent is a file or cannot be written."""
    path = Path(path)
    fix, cli_fix = _fix("")
    for parent in [path, *path.parents]:
        if parent.exists():
            if parent != path and not parent.is_dir():
                raise StoreError(
                    f"{path}: {parent} is a file, not a folder", fix=fix, cli_fix=cli_fix
                )
            break
    if path.exists() and not path.is_dir():
        raise StoreError(
            f"{path}: is a file, not a store; refusing to replace it", fix=fix, cli_fix=cli_fix
        )
    if path.is_dir():
        if not any(path.iterdir()):
            state = "new"
        elif not is_store(path):
            raise StoreError(
                f"{path}: exists and is not a jaxcable store; refusing to touch it",
                fix=fix,
                cli_fix=cli_fix,
            )
        else:
            foreign = _foreign_entries(path)
            if foreign:
                raise StoreError(
                    f"{path}: a jaxcable store that also holds {foreign}; refusing to touch it",
                    fix="move those files out or choose another path",
                    cli_fix="move those files out or choose another --out",
                )
            fmt = store_format(path)
            if overwrite:
                state = "replace"
            elif expect is not None and fmt == expect:
                state = "resume"
            else:
                raise StoreError(
                    f"{path}: holds a jaxcable store ({fmt})",
                    fix="choose another path or pass overwrite=True to replace it",
                    cli_fix="choose another --out or pass --overwrite to replace it",
                )
    else:
        state = "new"
    # The nearest existing ancestor must be writable (the store and its parents are created).
    ancestor = next(p for p in [path, *path.parents] if p.exists())
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise StoreError(
            f"{path}: cannot write in {ancestor} (permission denied)", fix=fix, cli_fix=cli_fix
        )
    return state


def _remove_store(path: Path) -> None:
    """Delete a jaxcable store (checked by :func:`check_output`: nothing foreign inside)."""
    if not is_store(path) or _foreign_entries(path):
        raise StoreError(f"{path}: not a jaxcable store; refusing to delete it")
    shutil.rmtree(path)


def _create(path: Path, layout: ResultLayout):
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=3)
    group.attrs.update(encode_attrs(layout.all_attrs()))
    coord_names = []
    for name, (dims, values, attrs) in layout.coords.items():
        values = np.asarray(values)
        if values.dtype.kind in "UO":  # labels: zarr's variable-length strings
            values = values.astype(object)
        arr = group.create_array(
            name,
            shape=values.shape,
            dtype=str if values.dtype.kind == "O" else values.dtype,
            dimension_names=list(dims),
            attributes=encode_attrs(attrs),
        )
        _writing(arr)[...] = values
        if name not in dims:
            coord_names.append(name)
    for name, var in layout.variables.items():
        attrs = dict(var.attrs)
        if coord_names:
            attrs["coordinates"] = " ".join(coord_names)
        group.create_array(
            name,
            shape=layout.plan.shape,
            chunks=layout.plan.chunk,
            dtype=var.dtype,
            fill_value=var.fill,
            dimension_names=list(layout.dims),
            attributes=encode_attrs(attrs),
        )
    progress = group.create_group(PROGRESS_GROUP)
    progress.create_array(
        "chunk_done",
        shape=(layout.plan.n_chunks,),
        chunks=(1,),
        dtype=bool,
        fill_value=False,
        attributes={"long_name": "chunk written completely (resume record)"},
    )
    return group


def _writing(arr):
    """``arr`` set to write every chunk, also one equal to the fill value: resume checks that a
    done chunk's files exist (the setting is per handle, not stored: zarr's default skips
    such chunks)."""
    return arr.with_config({"write_empty_chunks": True})


def _consolidate(path: Path) -> None:
    """Consolidate a finished store's metadata (one read opens it; xarray opens it without the
    warning it gives for unconsolidated stores)."""
    import zarr
    from zarr.errors import ZarrUserWarning

    with warnings.catch_warnings():
        # Known and accepted: zarr-python notes that consolidated metadata is not yet part of
        # the Zarr v3 specification; zarr-python and xarray read it (and it is only a cache of
        # the per-array metadata, which stays in place).
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=ZarrUserWarning)
        zarr.consolidate_metadata(str(path))


def _chunk_present(path: Path, layout: ResultLayout, k: int) -> bool:
    """Whether every variable's file of chunk ``k`` exists (Zarr v3 default chunk keys)."""
    idx = np.unravel_index(k, layout.plan.grid)
    key = "/".join(["c", *(str(int(i)) for i in idx)])
    return all((path / name / key).is_file() for name in layout.variables)


def _open_existing(path: Path, layout: ResultLayout, what: str):
    import zarr

    try:
        group = zarr.open_group(str(path), mode="r+")
        attrs = dict(group.attrs)
        done_arr = group[PROGRESS_GROUP]["chunk_done"]
    except Exception as err:  # noqa: BLE001 - any unreadable store is refused the same way
        raise StoreError(
            f"{path}: a jaxcable store that cannot be read ({type(err).__name__}: {err})",
            fix="choose another path or pass overwrite=True to replace it",
            cli_fix="choose another --out or pass --overwrite to replace it",
        ) from None
    if attrs.get("fingerprint") != layout.fingerprint:
        name = attrs.get(f"{what}_name") or attrs.get("title", "?")
        source = attrs.get(f"{what}_source") or "Python"
        raise StoreError(
            f"{path}: holds a different {what} ('{name}' from {source}): the robot, the "
            "grid, the states or the variants differ",
            fix="choose another path or pass overwrite=True to replace it",
            cli_fix="choose another --out or pass --overwrite to replace it",
        )
    chunk = tuple(decode_attr(attrs, "chunk_shape"))
    if chunk != layout.plan.chunk:
        layout = dataclasses.replace(layout, plan=Plan(shape=layout.plan.shape, chunk=chunk))
    return group, done_arr, layout


def run_result(
    layout: ResultLayout,
    path: str | Path,
    compute: Callable[[ResultLayout, list[int]], Iterable[tuple[int, tuple, dict]]],
    *,
    what: str,
    overwrite: bool = False,
    progress: bool = True,
    unit: str = "item",
    desc: str | None = None,
) -> StoreReport:
    r"""Compute a chunked result into the store ``path``, resuming a store of the same result.

    Args:
        layout: what the result holds (a store of another fingerprint is refused).
        path: the store directory (created, with its parents).
        compute: ``compute(layout, chunks)`` yields ``(k, region, {variable: array})`` for the
            chunk indices asked for (in any order; arrays of the region's shape).
        what: the result kind in messages and attribute names (``"sweep"``, ``"study"``).
        overwrite: replace a jaxcable store of another result (never another file or folder).
        progress: a progress bar (items per second, time left) on stderr.
        unit, desc: the progress bar's unit and label.

    Raises:
        StoreError: ``path`` holds something else, or cannot be written (before any work).
    """
    from tqdm.auto import tqdm

    path = Path(path)
    t0 = time.perf_counter()
    state = check_output(path, overwrite=overwrite, expect=layout.format)
    if state == "resume":
        try:
            group, done_arr, layout = _open_existing(path, layout, what)
        except StoreError:
            if not overwrite:
                raise
            state = "replace"
    if state == "replace":
        _remove_store(path)
    if state in ("new", "replace"):
        path.mkdir(parents=True, exist_ok=True)
        group = _create(path, layout)
        done_arr = group[PROGRESS_GROUP]["chunk_done"]
    done_arr = _writing(done_arr)
    plan = layout.plan
    done = np.asarray(done_arr[...], bool)
    repaired = 0
    for k in np.flatnonzero(done):
        if not _chunk_present(path, layout, int(k)):
            done[k] = False
            repaired += 1
    todo = [int(k) for k in np.flatnonzero(~done)]
    arrays = {name: _writing(group[name]) for name in layout.variables}
    bar = tqdm(
        total=plan.n_items,
        initial=plan.n_items - sum(plan.items(k) for k in todo),
        unit=unit,
        unit_scale=True,
        desc=desc or layout.attrs.get(f"{what}_name", what),
        disable=not progress or not todo,
        smoothing=0.1,
    )
    computed = 0
    try:
        for k, region, values in compute(layout, todo):
            for name, value in values.items():
                arrays[name][region] = value
            done_arr[k] = True  # only after the chunk's data is on disk
            computed += 1
            bar.update(plan.items(k))
    finally:
        bar.close()
    if computed == len(todo):
        _consolidate(path)
    return StoreReport(
        path=str(path),
        n_chunks=plan.n_chunks,
        computed=computed,
        skipped=plan.n_chunks - len(todo),
        items=sum(plan.items(k) for k in todo),
        seconds=time.perf_counter() - t0,
        repaired=repaired,
    )


def open_result(path: str | Path, fmt: str, what: str, *, require_complete: bool = True):
    r"""Open a store of format ``fmt`` as an :class:`xarray.Dataset` (lazy).

    Raises:
        StoreError: not a store of this kind, or (``require_complete``) chunks are missing.
    """
    import xarray as xr
    import zarr

    path = Path(path)
    found = store_format(path)
    if found is None:
        raise StoreError(
            f"{path}: not a jaxcable store",
            fix=f"write one with jaxcable.io.run_{what}(...)",
            cli_fix=f"write one with `jaxcable {what} CONFIG --out {path}`",
        )
    if found != fmt:
        raise StoreError(f"{path}: a {found} store, not a {fmt} store")
    try:
        group = zarr.open_group(str(path), mode="r")
        done = np.asarray(group[PROGRESS_GROUP]["chunk_done"][...], bool)
    except Exception as err:  # noqa: BLE001 - a damaged store is one clear error
        raise StoreError(f"{path}: a damaged jaxcable store ({type(err).__name__})") from None
    complete = bool(done.all())
    if require_complete and not complete:
        raise StoreError(
            f"{path}: incomplete {what} ({int(done.sum())} of {done.size} chunks)",
            fix=f"run the same run_{what} call again to finish it",
            cli_fix=f"run the same `jaxcable {what}` command again to finish it",
        )
    consolidated = (path / "zarr.json").is_file() and "consolidated_metadata" in json.loads(
        (path / "zarr.json").read_text()
    )
    return xr.open_dataset(path, engine="zarr", consolidated=consolidated)


def write_dataset(ds, path: str | Path, *, overwrite: bool = False) -> None:
    r"""Write a small, already computed dataset (a rollout's time series) as a store at
    ``path``: checked like :func:`check_output`, attributes encoded for netCDF, metadata
    consolidated, an empty resume record (one chunk, done)."""
    import zarr

    path = Path(path)
    state = check_output(path, overwrite=overwrite, expect=None)
    if state == "replace":
        _remove_store(path)
    path.mkdir(parents=True, exist_ok=True)
    ds = ds.copy()
    ds.attrs = encode_attrs(ds.attrs)
    for name in ds.variables:
        ds[name].attrs = encode_attrs(ds[name].attrs)
    ds.to_zarr(path, mode="w", consolidated=False, zarr_format=3)
    group = zarr.open_group(str(path), mode="r+")
    progress = group.create_group(PROGRESS_GROUP)
    done = progress.create_array("chunk_done", shape=(1,), dtype=bool, fill_value=False)
    done[0] = True
    _consolidate(path)


# --------------------------------------------------------------------------- sweeps


def _sweep_chunks(spec: SweepSpec, devices) -> Callable:
    def compute(layout: ResultLayout, todo: list[int]) -> Iterator:
        yield from iter_chunks(spec, layout.plan, todo, devices=devices)

    return compute


def run_sweep(
    spec: SweepSpec,
    path: str | Path,
    *,
    chunk_items: int = DEFAULT_CHUNK_ITEMS,
    overwrite: bool = False,
    progress: bool = True,
    devices=None,
) -> StoreReport:
    r"""Evaluate a sweep into the Zarr store ``path``, chunk by chunk, resuming if the store
    already holds part of the same sweep (see the module docstring).

    Args:
        spec: the sweep.
        path: the store directory (created, with its parents).
        chunk_items: items per chunk for a new store (a resumed store keeps its own chunks).
        overwrite: replace a jaxcable store of a different result (never needed to resume;
            never another file or folder).
        progress: show a progress bar (items per second and time left) on stderr.
        devices: JAX devices to shard over (default: all local devices).

    Raises:
        StoreError: ``path`` exists and holds something else, or cannot be written.
    """
    layout = sweep_layout(spec, chunk_items)
    return run_result(
        layout,
        path,
        _sweep_chunks(spec, devices),
        what="sweep",
        overwrite=overwrite,
        progress=progress,
        unit="pair",
        desc=spec.name,
    )


def open_sweep(path: str | Path, *, require_complete: bool = True):
    r"""Open a sweep store as an :class:`xarray.Dataset` (lazy).

    Raises:
        StoreError: not a jaxcable sweep store, or (``require_complete``) chunks are missing.
    """
    return open_result(path, SWEEP_FORMAT, "sweep", require_complete=require_complete)


# --------------------------------------------------------------------------- failure studies


def run_study(
    spec: StudySpec,
    path: str | Path,
    *,
    chunk_states: int = DEFAULT_CHUNK_STATES,
    overwrite: bool = False,
    progress: bool = True,
    devices=None,
) -> StoreReport:
    r"""Roll out a failure study into the Zarr store ``path``, chunk by chunk, resuming a store
    of the same study (see the module docstring): one compilation per planning variant, each
    chunk sharded over ``devices`` (default: all local devices).

    Raises:
        StoreError: ``path`` exists and holds something else, or cannot be written.
    """
    layout = study_layout(spec, chunk_states)

    def compute(layout: ResultLayout, todo: list[int]):
        return iter_study_chunks(spec, layout.plan, todo, devices=devices)

    return run_result(
        layout,
        path,
        compute,
        what="study",
        overwrite=overwrite,
        progress=progress,
        unit="rollout",
        desc=spec.name,
    )


def open_study(path: str | Path, *, require_complete: bool = True, names: bool = True):
    r"""Open a study store as an :class:`xarray.Dataset` (lazy). ``names``: the ``planning``
    coordinate as the variants' names (``"actuator"``, ...) instead of the stored integer
    codes (whose meanings are in its ``flag_meanings``).

    Raises:
        StoreError: not a jaxcable study store, or (``require_complete``) chunks are missing.
    """
    ds = open_result(path, STUDY_FORMAT, "study", require_complete=require_complete)
    return decode_planning(ds) if names else ds


def decode_planning(ds):
    """``ds`` with its integer ``planning`` coordinate replaced by the variants' names."""
    meanings = str(ds["planning"].attrs.get("flag_meanings", "")).split()
    if not meanings or ds["planning"].dtype.kind not in "iu":
        return ds
    labels = [meanings[int(i)] for i in ds["planning"].values]
    return ds.assign_coords(planning=("planning", labels, ds["planning"].attrs))


def write_trajectories(spec: StudySpec, path: str | Path, states: list[int], decimate: int = 10):
    r"""Roll out the chosen ``states`` of a study again with their time series, keep every
    ``decimate``-th control step, and write them into the study store at ``path`` as the group
    ``trajectories`` (``xarray.open_dataset(path, engine="zarr", group="trajectories")``):
    dimensions ``planning``, ``kept`` (the states), ``time``, ``axis`` and ``cable``. The batch
    path keeps no time series; this bounds their memory to the states asked for."""
    import jax
    import jax.numpy as jnp
    import xarray as xr

    from jaxcable.recovery.rollout import rollout

    if not states:
        return
    if decimate < 1:
        raise StoreError(f"decimate: expected a positive step, got {decimate}")
    chosen = spec.states.take(np.asarray(states))
    cases = chosen.cases(jnp.result_type(float))
    per_variant = []
    for planning in spec.planning:
        settings = spec.settings_at(planning, {p.name: float(p.values[0]) for p in spec.params})
        robot = spec.robot_at({p.name: float(p.values[0]) for p in spec.params})
        traj, _ = rollout(robot, cases, settings, record=True)
        per_variant.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:, ::decimate], traj))
    t = per_variant[0].t[0]
    m = spec.robot.n_cables

    def stack(name):
        return np.stack([getattr(tr, name) for tr in per_variant])

    ds = xr.Dataset(
        {
            "r": (("planning", "kept", "time", "axis"), stack("r"), {"units": "m"}),
            "v": (("planning", "kept", "time", "axis"), stack("v"), {"units": "m/s"}),
            "tension": (("planning", "kept", "time", "cable"), stack("tau"), {"units": "N"}),
            "torque": (("planning", "kept", "time", "cable"), stack("c"), {"units": "N m"}),
            "phase": (("planning", "kept", "time"), stack("phase").astype(np.int32), {}),
        },
        coords={
            "planning": (
                "planning",
                np.arange(len(spec.planning)),
                {"flag_meanings": " ".join(spec.planning)},
            ),
            "kept": ("kept", np.asarray(states), {"long_name": "state index in the study"}),
            "time": ("time", t, {"units": "s"}),
            "cable": ("cable", np.arange(1, m + 1)),
        },
        attrs={"decimate": int(decimate)},
    )
    ds.to_zarr(Path(path), group="trajectories", mode="w", consolidated=False, zarr_format=3)
    _consolidate(Path(path))
