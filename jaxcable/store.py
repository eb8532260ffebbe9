r"""Sweeps as labelled data: xarray Datasets and resumable, chunk-by-chunk Zarr stores.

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

from jaxcable.sweep import DEFAULT_CHUNK_ITEMS, PARAM_UNITS, Plan, SweepSpec, iter_chunks, plan

__all__ = [
    "SweepReport",
    "StoreError",
    "run_sweep",
    "open_sweep",
    "dataset_from_arrays",
    "trajectory_dataset",
]

FORMAT = "jaxcable-sweep/1"
_VARS = {
    "a_min": ("smallest acceleration along the direction", "m/s^2"),
    "a_max": ("largest acceleration along the direction", "m/s^2"),
    "feasible": ("static and dynamic equilibrium possible (else limits are NaN)", "1"),
}


class StoreError(RuntimeError):
    """The output path holds something this sweep must not overwrite (message says why)."""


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


def _version() -> str:
    from jaxcable import __version__

    return __version__


def _robot_attrs(spec: SweepSpec) -> dict:
    return {
        f.name: np.asarray(getattr(spec.robot, f.name)).tolist()
        for f in dataclasses.fields(spec.robot)
    }


def attributes(spec: SweepSpec, layout: Plan) -> dict:
    r"""The store's global attributes (JSON-serialisable)."""
    return {
        "format": FORMAT,
        "title": f"jaxcable acceleration limits: {spec.name}",
        "sweep_name": spec.name,
        "sweep_description": spec.description,
        "sweep_text": spec.text,
        "sweep_source": spec.source,
        "fingerprint": spec.fingerprint(),
        "jaxcable_version": _version(),
        "robot": _robot_attrs(spec),
        # User-facing cable numbers are 1-based (paper); 0 means the intact robot.
        "broken_cable": 0 if spec.broken is None else spec.broken + 1,
        "direction_rule": spec.rule,
        "target": None if spec.target is None else np.asarray(spec.target).tolist(),
        "speed_m_s": float(spec.speed),
        "method": spec.method,
        "chunk_shape": list(layout.chunk),
        "units": "SI: m, m/s, m/s^2, N, N m, kg",
    }


def _coords(spec: SweepSpec) -> dict[str, tuple[tuple[str, ...], np.ndarray, dict]]:
    """name -> (dims, values, attrs) for every coordinate variable."""
    out: dict[str, tuple[tuple[str, ...], np.ndarray, dict]] = {}
    for p in spec.params:
        out[p.name] = ((p.name,), p.values, {"units": PARAM_UNITS[p.name]})
    out["actuator"] = (
        ("actuator",),
        np.asarray(spec.actuator, bool),
        {"long_name": "with actuator dynamics (torque rows of eq. 17)"},
    )
    for a in spec.axes:
        out[a.name] = ((a.name,), a.values, {"units": a.units})
    if spec.directions is not None:
        dirs = np.asarray(spec.directions, float)
        out["direction"] = (("direction",), np.arange(len(dirs)), {"long_name": "direction index"})
        for i, c in enumerate("xyz"):
            label = "line unit vector e" if spec.rule == "line" else "unit direction d"
            out[f"dir_{c}"] = (("direction",), dirs[:, i], {"long_name": f"{label}, {c}"})
        for name, values in spec.direction_coords.items():
            out[name] = (("direction",), np.asarray(values, float), {"units": "deg"})
    return out


def dataset_from_arrays(spec: SweepSpec, a_min, a_max, feasible, *, chunk_items=None):
    r"""A labelled :class:`xarray.Dataset` from full result arrays of ``spec.shape``."""
    import xarray as xr

    layout = plan(spec, chunk_items or DEFAULT_CHUNK_ITEMS)
    coords = {k: xr.Variable(d, v, attrs=a) for k, (d, v, a) in _coords(spec).items()}
    data = {}
    for name, arr in (("a_min", a_min), ("a_max", a_max), ("feasible", feasible)):
        long_name, units = _VARS[name]
        data[name] = xr.Variable(spec.dims, arr, attrs={"long_name": long_name, "units": units})
    return xr.Dataset(data, coords=coords, attrs=attributes(spec, layout))


def _json_attrs(attrs: dict) -> dict:
    return json.loads(json.dumps(attrs))


def _create(path: Path, spec: SweepSpec, layout: Plan):
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=3)
    group.attrs.update(_json_attrs(attributes(spec, layout)))
    coord_names = []
    for name, (dims, values, attrs) in _coords(spec).items():
        values = np.asarray(values)
        arr = group.create_array(
            name, shape=values.shape, dtype=values.dtype, dimension_names=list(dims),
            attributes=attrs,
        )  # fmt: skip
        arr[...] = values
        if name not in dims:
            coord_names.append(name)
    for name, (long_name, units) in _VARS.items():
        is_bool = name == "feasible"
        attrs = {"long_name": long_name, "units": units}
        if coord_names:
            attrs["coordinates"] = " ".join(coord_names)
        group.create_array(
            name, shape=layout.shape, chunks=layout.chunk,
            dtype=bool if is_bool else spec.dtype, fill_value=False if is_bool else np.nan,
            dimension_names=list(spec.dims), attributes=attrs,
        )  # fmt: skip
    done = group.create_array(
        "chunk_done", shape=(layout.n_chunks,), chunks=(1,), dtype=bool, fill_value=False,
        dimension_names=["chunk"],
        attributes={"long_name": "chunk written completely (resume record)"},
    )  # fmt: skip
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
            f"{path}: exists but is not a readable Zarr store ({err}); choose another --out "
            f"or pass --overwrite to replace it"
        ) from err
    if attrs.get("format") != FORMAT or "chunk_done" not in group:
        raise StoreError(
            f"{path}: exists and is not a jaxcable sweep store; choose another --out or pass "
            f"--overwrite to replace it"
        )
    if attrs.get("fingerprint") != spec.fingerprint():
        raise StoreError(
            f"{path}: holds a different sweep ('{attrs.get('sweep_name')}' from "
            f"{attrs.get('sweep_source') or 'Python'}): the robot, grid or variant differ; "
            f"choose another --out or pass --overwrite to replace it"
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
    arrays = {name: group[name] for name in _VARS}
    skipped_items = sum(layout.items(int(k)) for k in np.flatnonzero(done))
    bar = tqdm(
        total=layout.n_items, initial=skipped_items, unit="pair", unit_scale=True,
        desc=spec.name, disable=not progress or not todo, smoothing=0.1,
    )  # fmt: skip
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
        path=str(path), n_chunks=layout.n_chunks, computed=computed,
        skipped=layout.n_chunks - len(todo), items=sum(layout.items(k) for k in todo),
        seconds=time.perf_counter() - t0,
    )  # fmt: skip


def open_sweep(path: str | Path, *, require_complete: bool = True):
    r"""Open a sweep store as an :class:`xarray.Dataset` (lazy; without ``chunk_done``).

    Raises:
        StoreError: not a jaxcable sweep store, or (``require_complete``) chunks are missing.
    """
    import xarray as xr

    path = Path(path)
    if not _is_store(path):
        raise StoreError(f"{path}: not a Zarr store (run `jaxcable sweep CONFIG --out {path}`)")
    ds = xr.open_dataset(path, engine="zarr", consolidated=False)
    if ds.attrs.get("format") != FORMAT:
        raise StoreError(f"{path}: not a jaxcable sweep store (format {ds.attrs.get('format')})")
    done = ds["chunk_done"].values
    if require_complete and not done.all():
        raise StoreError(
            f"{path}: incomplete sweep ({int(done.sum())} of {done.size} chunks); run the same "
            f"`jaxcable sweep` command again to finish it"
        )
    return ds.drop_vars("chunk_done")


def trajectory_dataset(robot, traj, summary, info: dict | None = None):
    r"""A rollout (:func:`jaxcable.simulate.simulate`) as a labelled :class:`xarray.Dataset`:
    dimensions ``time`` [s], ``axis`` (x, y, z) and ``cable`` (1-based, as in the paper); the
    summary and the case file's text in the attributes. Write it with ``ds.to_zarr(path)``."""
    import xarray as xr

    from jaxcable.simulate import PHASES

    m = robot.n_cables
    t = np.asarray(traj.t)
    # The ``axis`` dimension (x, y, z) has no string coordinate: Zarr v3 has no stable string
    # dtype; its order is in the attributes.
    coords = {
        "time": ("time", t, {"units": "s"}),
        "cable": ("cable", np.arange(1, m + 1), {"long_name": "cable (1-based)"}),
    }

    def var(x, dims, units, long_name):
        return (dims, np.asarray(x), {"units": units, "long_name": long_name})

    data = {
        "r": var(traj.r, ("time", "axis"), "m", "end-effector position"),
        "v": var(traj.v, ("time", "axis"), "m/s", "end-effector velocity"),
        "r_est": var(traj.r_est, ("time", "axis"), "m", "position by direct kinematics"),
        "a_cmd": var(traj.a_cmd, ("time", "axis"), "m/s^2", "commanded acceleration"),
        "tension": var(traj.tau, ("time", "cable"), "N", "cable tension (plant)"),
        "torque": var(traj.c, ("time", "cable"), "N m", "applied motor torque"),
        "taut": var(traj.taut, ("time", "cable"), "1", "cable taut"),
        "phase": var(traj.phase, ("time",), "1", "phase: " + ", ".join(
            f"{i} {p}" for i, p in enumerate(PHASES))),
        "a_min": var(traj.lo, ("time",), "m/s^2", "lower acceleration limit along the line"),
        "a_max": var(traj.hi, ("time",), "m/s^2", "upper acceleration limit along the line"),
        "v_perp": var(traj.v_perp, ("time",), "m/s", "speed orthogonal to the direction of SP"),
    }  # fmt: skip
    attrs = {"format": "jaxcable-rollout/1", "jaxcable_version": _version(),
             "axis": "x, y, z (the 'axis' dimension)",
             "robot": {f.name: np.asarray(getattr(robot, f.name)).tolist()
                       for f in dataclasses.fields(robot)},
             "summary": summary_dict(summary)}  # fmt: skip
    for key, value in (info or {}).items():
        attrs[f"case_{key}"] = value
    return xr.Dataset(data, coords=coords, attrs=json.loads(json.dumps(attrs)))


def summary_dict(summary) -> dict:
    r"""A :class:`~jaxcable.simulate.Summary` as plain JSON types (NaN -> None)."""
    out = {}
    for key, value in summary._asdict().items():
        x = np.asarray(value)
        if x.dtype == bool:
            out[key] = bool(x)
        elif np.issubdtype(x.dtype, np.integer):
            out[key] = int(x)
        else:
            out[key] = None if not np.isfinite(x) else float(x)
    return out
