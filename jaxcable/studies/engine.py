r"""The study engine: a :class:`~jaxcable.studies.spec.StudySpec` rolled out chunk by chunk.

:func:`study_layout` lays a study out on its labelled dimensions (parameters, ``planning``,
``state``) and cuts the states into chunks; :func:`iter_study_chunks` rolls the chunks out with
the batch rollout (:func:`jaxcable.recovery.rollout.simulate_batch`: one compilation for every
planning variant, sharded over the local devices), small chunks several to a batch
(:func:`chunks_per_batch`), two batches dispatched ahead of the one copied back;
:func:`compute` keeps the results in memory. States outside the nominal workspace are not
simulated: their places in a batch are filled with a copy of a state that is (the batch keeps
its compiled shape) and their metrics are the fill values (NaN, False, -1), flagged by
``simulated``.

A study of ``dtype="float32"`` casts the robot, the settings and the states to float32
(:func:`cast_floats`) and traces its rollout with 64-bit types disabled
(:func:`study_precision`), so that no constant of the rollout promotes it back to float64
while the process runs in float64 (the command line enables it); its float metrics are stored
as float32.
"""

from __future__ import annotations

import collections
import contextlib
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable._version import __version__
from jaxcable.chunks import Plan, ResultLayout, Variable, plan_chunks, work_units
from jaxcable.errors import InputError
from jaxcable.model.robot import robot_dict
from jaxcable.recovery.metrics import SUMMARY_FIELDS, store_variables
from jaxcable.recovery.rollout import simulate_batch
from jaxcable.recovery.types import planning_settings
from jaxcable.studies.spec import DEFAULT_CHUNK_STATES, DTYPES, PARAM_UNITS, StudySpec
from jaxcable.studies.states import failure_name, state_coords

__all__ = [
    "FORMAT",
    "METRICS",
    "study_layout",
    "iter_study_chunks",
    "chunks_per_batch",
    "BATCH_STATES",
    "compute",
    "cast_floats",
    "in_study_dtype",
    "study_precision",
]

FORMAT = "jaxcable-study/2"  # 2: the metrics table of 0.3 (per phase), labels by name

#: States per rollout batch of a study run (:func:`chunks_per_batch`): chunks smaller than this
#: are rolled out several at a time (at most a row's: one parameter point and variant).
BATCH_STATES = 256
#: Rollout batches dispatched ahead of the one whose results are collected.
_IN_FLIGHT = 2
#: Every :class:`~jaxcable.recovery.types.Summary` field (the metrics table,
#: :data:`jaxcable.recovery.metrics.METRICS`), and ``simulated``.
METRICS = (*SUMMARY_FIELDS, "simulated")
_SIMULATED = (np.dtype(bool), False, {"long_name": "rolled out (in the nominal workspace)"})
_VARIABLES = {
    dtype: {**store_variables(float_dtype=np.dtype(dtype)), "simulated": _SIMULATED}
    for dtype in DTYPES
}


def _variable(name: str, dtype: str = "float64") -> Variable:
    dt, fill, attrs = _VARIABLES[dtype][name]
    return Variable(dt, fill, dict(attrs))


def cast_floats(tree, dtype):
    r"""Every float leaf of the PyTree ``tree`` (JAX or NumPy arrays, Python floats) as a JAX
    array of ``dtype``; integer and bool leaves and static fields unchanged. For a robot,
    :class:`~jaxcable.recovery.Settings` or a :class:`~jaxcable.recovery.FailureCase`."""

    def cast(x):
        if isinstance(x, float) or (
            hasattr(x, "dtype") and jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
        ):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)


def in_study_dtype(spec: StudySpec, robot, settings):
    """``(robot, settings)`` in the study's dtype: cast for float32 (:func:`cast_floats`; call
    it under :func:`study_precision`), unchanged for float64 (Python floats stay weak)."""
    if spec.dtype == "float64":
        return robot, settings
    dtype = jnp.dtype(spec.dtype)
    return cast_floats(robot, dtype), cast_floats(settings, dtype)


def study_precision(dtype: str):
    r"""The context a study of ``dtype`` traces and dispatches its rollouts in: for float32,
    JAX's 64-bit types disabled (:func:`jax.enable_x64` ``(False)``, this thread only): with
    float64 enabled, constants of the rollout made without a dtype (``jnp.array([1.0, 0,
    0])`` in the line planner, the first that strict promotion reports) would be float64 and
    promote the float32 carry of the time loop, which ``lax.scan`` refuses. For float64,
    nothing (as before)."""
    return jax.enable_x64(False) if dtype == "float32" else contextlib.nullcontext()


def study_layout(spec: StudySpec, chunk_states: int = DEFAULT_CHUNK_STATES) -> ResultLayout:
    r"""The :class:`~jaxcable.chunks.ResultLayout` of a study: the metrics of every state and
    variant, per-state coordinates (``r_fail``, ``v_fail``, ``t_fail``, ``broken`` 1-based,
    ``sp``, ``in_workspace``) and chunks of ``chunk_states`` states."""
    plan = plan_chunks(spec.shape, len(spec.params) + 1, chunk_states)
    coords = {p.name: ((p.name,), p.values, {"units": PARAM_UNITS[p.name]}) for p in spec.params}
    # The variants by name (plain ``xr.open_zarr`` selects them: ``sel(planning="actuator")``).
    coords["planning"] = (
        ("planning",),
        np.array(spec.planning, dtype=str),
        {"long_name": "planning variant"},
    )
    coords.update(state_coords(spec.states))  # written chunk by chunk when sampled
    static = {
        k: getattr(spec.settings, k)
        for k in ("rate", "substeps", "duration", "max_replans", "angles")
    }
    floats = {k: float(getattr(spec.settings, k)) for k in PARAM_UNITS if hasattr(spec.settings, k)}
    attrs = {
        "title": f"jaxcable failure study: {spec.name}",
        "study_name": spec.name,
        "study_description": spec.description,
        "study_text": spec.text,
        "study_source": spec.source,
        "jaxcable_version": __version__,
        "robot": robot_dict(spec.robot),
        "settings": {**static, **floats, "limit_tol": float(spec.settings.limit_tol)},
        "limit_tol": float(spec.settings.limit_tol),
        "tolerance_policy": (
            "a limit is violated when exceeded by more than limit_tol times its range "
            "(torques c_max - c_min, tensions and force shortfalls tau_max - tau_min)"
        ),
        "safe_poses": {
            failure_name(b): np.asarray(p).tolist() for b, p in sorted(spec.sp.items(), key=str)
        },
        "planning_variants": list(spec.planning),
        "units": "SI: m, m/s, s, N, N m",
        "dtype": spec.dtype,
    }
    return ResultLayout(
        format=FORMAT,
        fingerprint=spec.fingerprint(),
        dims=spec.dims,
        plan=plan,
        variables={name: _variable(name, spec.dtype) for name in METRICS},
        coords=coords,
        attrs=attrs,
    )


def _pad(x: np.ndarray, n: int) -> np.ndarray:
    if len(x) == n:
        return x
    return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


def chunks_per_batch(plan: Plan, batch_states: int | None = None) -> int:
    r"""How many chunks of a study's ``plan`` one rollout batch takes: as many of a row's chunks
    (one parameter point and planning variant) as fit in ``batch_states`` states (default
    :data:`BATCH_STATES`), at least one. Small chunks (fine-grained resuming) then still
    roll out in batches large enough to keep the devices busy: the small study's 16-state
    chunks cost 0.083 s each on this project's 2-core machine, its 48-state batches of three
    0.17 s."""
    size = plan.chunk[-1]
    batch = BATCH_STATES if batch_states is None else batch_states
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise InputError(
            f"batch_states: expected a positive integer, got {batch!r}", field="batch_states"
        )
    return max(1, min(plan.grid[-1], batch // size))


def iter_study_chunks(
    spec: StudySpec,
    plan: Plan,
    chunks: list[int] | None = None,
    *,
    devices=None,
    simulate=simulate_batch,
    per_batch: int = 1,
) -> Iterator[tuple[int, tuple[slice, ...], dict[str, np.ndarray]]]:
    r"""Roll out chunks (default: all, in order) and yield ``(k, region, metrics)`` with NumPy
    arrays of the region's shape. The chunks are rolled out ``per_batch`` at a time
    (:func:`~jaxcable.chunks.work_units`: chunks of one row of the plan, in order; see
    :func:`chunks_per_batch`), every batch padded to ``per_batch`` chunks' states, and the
    planning variant is data, so a study compiles once; memory is bounded by three batches
    (two in flight while one is collected; no time series). XLA compiles each batch shape
    on its own: another ``per_batch`` gives the same results to rounding
    (tests/test_runs.py), the same one bitwise.
    ``simulate``: the batch rollout, with
    :func:`~jaxcable.recovery.rollout.simulate_batch`'s signature and results (the run layer
    passes one that keeps its traced program, :mod:`jaxcable.runs.programs`)."""
    chunks = list(range(plan.n_chunks)) if chunks is None else list(chunks)
    n_outer = len(spec.params)
    size = plan.chunk[-1] * per_batch

    def dispatch(unit):
        first = plan.region(unit[0])  # every chunk of a unit has the same row
        values = {
            p.name: float(p.values[s.start])
            for p, s in zip(spec.params, first[:n_outer], strict=True)
        }
        planning = spec.planning[first[n_outer].start]
        regions = [plan.region(k) for k in unit]
        # The unit's states, chunk after chunk (made once); the rolled-out ones are the rows
        # inside the nominal workspace.
        states = spec.states.take(
            np.concatenate([np.arange(r[-1].start, r[-1].stop) for r in regions])
        )
        run = np.flatnonzero(states.in_workspace)
        parts = list(zip(unit, regions, strict=True))
        if len(run) == 0:
            return parts, states, run, None
        # The states are made (and checked against the workspace) as in float64; only the
        # rollout runs in the study's dtype.
        with study_precision(spec.dtype):
            dtype = jnp.result_type(float)  # float32 under study_precision("float32")
            cases = states.take(_pad(run, size)).cases(dtype)
            robot = jax.tree_util.tree_map(jnp.asarray, spec.robot_at(values))
            # The planning variant as data: every variant of the study shares one compilation.
            settings = planning_settings(
                spec.settings_at(planning, values), planning, among=spec.planning
            )
            robot, settings = in_study_dtype(spec, robot, settings)
            summary = simulate(robot, cases, settings, devices=devices)
        return parts, states, run, summary

    def collect(pending):
        parts, states, run, summary = pending
        # Every metric over the unit's states (fill values where not rolled out), then cut
        # into its chunks.
        unit_values = {}
        for name in METRICS:
            var = _variable(name, spec.dtype)
            arr = np.full(states.n, var.fill, var.dtype)
            if name == "simulated":
                arr[run] = True
            elif summary is not None:
                arr[run] = np.asarray(getattr(summary, name))[: len(run)]
            unit_values[name] = arr
        at = 0  # the chunk's first row among the unit's states
        for k, region in parts:
            shape = tuple(s.stop - s.start for s in region)
            n = region[-1].stop - region[-1].start
            yield k, region, {m: v[at : at + n].reshape(shape) for m, v in unit_values.items()}
            at += n

    # Two batches in flight (dispatched to the devices, JAX's dispatch being asynchronous)
    # while the caller writes the one before: with one, the devices waited for the writes
    # between two batches.
    pending: collections.deque = collections.deque()
    for unit in work_units(plan, chunks, per_batch):
        pending.append(dispatch(unit))
        if len(pending) > _IN_FLIGHT:
            yield from collect(pending.popleft())
    while pending:
        yield from collect(pending.popleft())


def compute(
    spec: StudySpec,
    chunk_states: int = DEFAULT_CHUNK_STATES,
    *,
    devices=None,
    simulate=simulate_batch,
    batch_states: int | None = None,
):
    r"""Roll out a whole study in memory; returns the labelled :class:`xarray.Dataset` (the
    layout of a store written by :func:`jaxcable.runs.run_study`). ``simulate``: the batch
    rollout, as for :func:`iter_study_chunks` (e.g. a program store's ``simulate_batch``).
    ``batch_states``: states per rollout batch (:func:`chunks_per_batch`); default one chunk
    per batch (a fixed batch shape of ``chunk_states`` states, which the design tools
    reuse), where :func:`~jaxcable.runs.run_study` takes :data:`BATCH_STATES`."""
    layout = study_layout(spec, chunk_states)
    arrays = layout.empty()
    per_batch = 1 if batch_states is None else chunks_per_batch(layout.plan, batch_states)
    chunks = iter_study_chunks(
        spec, layout.plan, devices=devices, simulate=simulate, per_batch=per_batch
    )
    for _, region, values in chunks:
        for name, value in values.items():
            arrays[name][region] = value
    return layout.dataset(arrays)
