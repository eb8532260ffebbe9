r"""The run entry points of each result kind on :func:`jaxcable.runs.engine.run_chunks`:
:func:`run_sweep` (acceleration maps), :func:`run_study` (failure studies) and
:func:`keep_trajectories` (time series of chosen study states, a sub-group of the study
store). The chunk sources (:class:`SweepChunks`, :class:`StudyChunks`) are picklable, so the
same chunks run here, on Dask workers or in the shards of a job array.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from jaxcable.chunks import work_units
from jaxcable.errors import StoreError
from jaxcable.io.store import StoreReport, chunk_coords, write_group
from jaxcable.maps.dataset import sweep_layout
from jaxcable.maps.engine import DEFAULT_CHUNK_ITEMS, iter_chunks
from jaxcable.maps.spec import SweepSpec
from jaxcable.recovery.rollout import simulate_batch
from jaxcable.runs.engine import DaskTarget, run_chunks
from jaxcable.runs.programs import store_for_cache
from jaxcable.studies.engine import (
    BATCH_STATES,
    chunks_per_batch,
    in_study_dtype,
    iter_study_chunks,
    study_layout,
    study_precision,
)
from jaxcable.studies.spec import DEFAULT_CHUNK_STATES, StudySpec
from jaxcable.studies.states import state_columns

__all__ = ["run_sweep", "run_study", "keep_trajectories", "SweepChunks", "StudyChunks"]


def _host_arrays(spec):
    """``spec`` with the JAX arrays of its robot and settings as NumPy arrays."""
    import jax

    changes = {}
    for name in ("robot", "settings"):
        value = getattr(spec, name, None)
        if value is not None:
            changes[name] = jax.tree_util.tree_map(
                lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, value
            )
    return dataclasses.replace(spec, **changes) if changes else spec


@dataclasses.dataclass(frozen=True)
class SweepChunks:
    """The chunks of a sweep (:func:`jaxcable.maps.engine.iter_chunks`)."""

    spec: SweepSpec
    devices: object = None

    def iter_chunks(self, layout, todo):
        return iter_chunks(self.spec, layout.plan, list(todo), devices=self.devices)

    def __getstate__(self):
        # Devices stay on the host that made them (a Dask worker uses its own), and JAX arrays
        # travel as NumPy arrays: unpickled in a process that has not yet enabled float64 they
        # would come back as float32.
        return {"spec": _host_arrays(self.spec), "devices": None}

    def __setstate__(self, state):
        object.__setattr__(self, "spec", state["spec"])
        object.__setattr__(self, "devices", None)


@dataclasses.dataclass(frozen=True)
class StudyChunks(SweepChunks):
    """The chunks of a failure study (:func:`jaxcable.studies.engine.iter_study_chunks`), each
    with the rows of the per-state coordinates it writes
    (:func:`jaxcable.io.store.chunk_coords`: the states are made chunk by chunk, never whole)."""

    spec: StudySpec

    @staticmethod
    def per_batch(layout) -> int:
        """Chunks per rollout batch: the layout's ``batch_states`` (:func:`run_study` records
        it; a resumed store's layout carries the store's own), else the default."""
        return chunks_per_batch(layout.plan, layout.attrs.get("batch_states"))

    def units(self, layout, todo) -> list[list[int]]:
        """The chunks ``todo`` as the units that are rolled out as one batch each (a Dask task
        each; :func:`~jaxcable.studies.engine.chunks_per_batch`)."""
        return work_units(layout.plan, todo, self.per_batch(layout))

    def iter_chunks(self, layout, todo):
        store = store_for_cache()
        simulate = simulate_batch if store is None else store.simulate_batch
        chunks = iter_study_chunks(
            self.spec,
            layout.plan,
            list(todo),
            devices=self.devices,
            simulate=simulate,
            per_batch=self.per_batch(layout),
        )
        for k, region, values in chunks:
            names = chunk_coords(layout, k)
            if names:
                rows = region[-1]
                coords = state_columns(self.spec.states, rows.start, rows.stop)
                values = {**values, **{name: coords[name] for name in names}}
            yield k, region, values


def run_sweep(
    spec: SweepSpec,
    path: str | Path,
    *,
    chunk_items: int = DEFAULT_CHUNK_ITEMS,
    overwrite: bool = False,
    progress=True,
    devices=None,
    dask: DaskTarget | None = None,
    client=None,
    shard: tuple[int, int] | None = None,
) -> StoreReport:
    r"""Evaluate a sweep into the Zarr store ``path``, chunk by chunk, resuming a store of the
    same sweep (:func:`jaxcable.runs.engine.run_chunks`: ``progress``, ``dask``, ``client``,
    ``shard``). ``chunk_items``: items per chunk of a new store; ``devices``: the JAX devices
    to shard each chunk over here (default: all local devices)."""
    return run_chunks(
        sweep_layout(spec, chunk_items),
        path,
        SweepChunks(spec, devices),
        what="sweep",
        overwrite=overwrite,
        progress=progress,
        unit="pair",
        desc=spec.name,
        dask=dask,
        client=client,
        shard=shard,
    )


def run_study(
    spec: StudySpec,
    path: str | Path,
    *,
    chunk_states: int = DEFAULT_CHUNK_STATES,
    overwrite: bool = False,
    progress=True,
    devices=None,
    dask: DaskTarget | None = None,
    client=None,
    shard: tuple[int, int] | None = None,
    batch_states: int | None = None,
) -> StoreReport:
    r"""Roll out a failure study into the Zarr store ``path``, chunk by chunk, resuming a store
    of the same study (:func:`jaxcable.runs.engine.run_chunks`): one compilation per process,
    each batch sharded over ``devices`` here. ``batch_states``: states per rollout batch
    (default :data:`~jaxcable.studies.engine.BATCH_STATES`): chunks of fewer states are rolled
    out several at a time, a Dask task or a shard's batch each
    (:func:`~jaxcable.studies.engine.chunks_per_batch`). The store records it, and a resume
    or a shard of a store takes the store's value, whatever it is given: another batch size
    would give the same results to rounding only (XLA compiles each batch shape on its
    own)."""
    layout = study_layout(spec, chunk_states)
    # Recorded in the store: a resume (another process, a shard) takes the store's own.
    batch = BATCH_STATES if batch_states is None else batch_states
    layout = dataclasses.replace(layout, attrs={**layout.attrs, "batch_states": batch})
    StudyChunks.per_batch(layout)  # a bad value: one error before any work
    return run_chunks(
        layout,
        path,
        StudyChunks(spec, devices),
        what="study",
        overwrite=overwrite,
        progress=progress,
        unit="rollout",
        desc=spec.name,
        dask=dask,
        client=client,
        shard=shard,
    )


def keep_trajectories(
    spec: StudySpec, path: str | Path, states: list[int], decimate: int = 10
) -> None:
    r"""Roll out the chosen ``states`` of a study again with their time series, keep every
    ``decimate``-th control step, and write them into the study store at ``path`` as the group
    ``trajectories`` (``xarray.open_dataset(path, engine="zarr", group="trajectories")``):
    dimensions ``planning`` (by name), ``kept`` (the states), ``time``, ``axis`` and
    ``cable``. The batch path keeps no time series; this bounds their memory to the states
    asked for."""
    import jax
    import jax.numpy as jnp
    import xarray as xr

    from jaxcable.recovery.rollout import rollout

    if not states:
        return
    if decimate < 1:
        raise StoreError(f"decimate: expected a positive step, got {decimate}")
    chosen = spec.states.take(np.asarray(states))
    first = {p.name: float(p.values[0]) for p in spec.params}
    per_variant = []
    for planning in spec.planning:
        with study_precision(spec.dtype):  # in the study's dtype, as its metrics
            cases = chosen.cases(jnp.result_type(float))  # float32 under study_precision
            robot, settings = in_study_dtype(
                spec, spec.robot_at(first), spec.settings_at(planning, first)
            )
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
            "planning": ("planning", np.array(spec.planning, dtype=object)),
            "kept": ("kept", np.asarray(states), {"long_name": "state index in the study"}),
            "time": ("time", t, {"units": "s"}),
            "cable": ("cable", np.arange(1, m + 1)),
        },
        attrs={"decimate": int(decimate)},
    )
    write_group(ds, path, "trajectories")
