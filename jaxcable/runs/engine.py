r"""Running a chunked result into its store: planning the chunks left, dispatching them,
resuming, repairing, progress, and where the chunks run.

:func:`run_chunks` is the one driver of sweeps, failure studies and anything else laid out as
a :class:`~jaxcable.chunks.ResultLayout`: it checks the output before any work, holds the
store's run lock (a second run on a store in use is refused at once:
:class:`~jaxcable.io.store.StoreInUse`), creates or resumes the store
(:func:`~jaxcable.io.store.prepare_store`: a chunk recorded as done whose data is missing is
computed again), and runs the chunks left

* **here** (the default): in this process, the next batches dispatched to the devices before
  the current one is written (the source's own pipelining);
* **on a Dask cluster** (``scheduler=`` a running scheduler's address, ``workers=N`` a local
  cluster of N processes, or ``client=``): one task per unit of work (a chunk, or the few small
  chunks of a failure study rolled out as one batch: the source's ``units``), which computes
  its chunks on the worker and writes each one's region into the one store, then records it
  done; the client waits and shows progress. A worker lost mid-task loses nothing: Dask runs
  the task again elsewhere (the writes are idempotent) and the resume record only says "done"
  after the data is there;
* **as one shard of a job array** (``shard=(K, N)``, 0 <= K < N): the chunks ``k`` with
  ``k % N == K``, in processes that share the store without talking to each other (each holds
  its shard's lock; the run lock is shared between shards and exclusive otherwise). Whichever
  shard finds every chunk done consolidates the store; a killed shard is rerun as it was.

The chunk ``source`` is an object with ``iter_chunks(layout, todo)`` yielding
``(k, region, {variable: array})`` (and picklable, for Dask), and optionally ``units(layout,
todo)``, the chunks ``todo`` as lists computed together (default: each chunk alone):
:class:`~jaxcable.runs.results.StudyChunks`, :class:`~jaxcable.runs.results.SweepChunks`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
import uuid
from pathlib import Path

from jaxcable.chunks import ResultLayout
from jaxcable.errors import InputError
from jaxcable.io.store import (
    ChunkWriter,
    StoreReport,
    check_output,
    finish_store,
    prepare_store,
    remove_lock_files,
    store_lock,
)
from jaxcable.runs.progress import Progress, as_progress

__all__ = ["run_chunks", "parse_shard", "DaskTarget"]


@dataclasses.dataclass(frozen=True)
class DaskTarget:
    r"""Where Dask tasks go: a running scheduler's ``address``, or a local cluster of
    ``workers`` processes (one thread each) started for the run and closed after it."""

    address: str | None = None
    workers: int | None = None

    def __post_init__(self):
        if (self.address is None) == (self.workers is None):
            raise InputError("dask: give a scheduler address or a number of workers, not both")
        if self.workers is not None and (
            isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1
        ):
            raise InputError(
                f"workers: expected a positive number of processes, got {self.workers!r}",
                field="workers",
            )


def parse_shard(text: str) -> tuple[int, int]:
    r"""``"K/N"`` (0 <= K < N) as ``(K, N)``; a bad value is one clear error."""
    try:
        k, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        k = n = -1
    if not (n >= 1 and 0 <= k < n):
        raise InputError(
            f"shard: expected K/N with 0 <= K < N (e.g. 0/4 for the first of 4), got {text!r}",
            field="shard",
        )
    return k, n


#: The client's JAX settings that a Dask worker takes when it starts: float64, and the
#: client's compilation cache (:mod:`jaxcable.runs._worker`). Programs that the workers
#: compiled themselves gave stores that differed from the plain run's in the last bits (5e-12
#: relative, one metric of one rollout of 12: a worker process starts in another environment);
#: loading the programs the client compiled, the stores are equal bitwise (tests/test_runs.py).
_JAX_SETTINGS = (
    "jax_enable_x64",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
)


def _jax_settings() -> dict:
    import jax

    return {name: getattr(jax.config, name) for name in _JAX_SETTINGS}


def _units(source, layout: ResultLayout, todo) -> list[list[int]]:
    """The chunks ``todo`` as the source's units of work (each chunk alone by default)."""
    units = getattr(source, "units", None)
    return [[int(k)] for k in todo] if units is None else units(layout, todo)


def _source(source):
    """The chunk source, as the result of a Dask task (:func:`_run_dask`)."""
    return source


def _dask_unit(source, path: str, layout: ResultLayout, unit: list[int], settings: dict) -> int:
    """One Dask task: compute the chunks of ``unit`` on the worker (one batch), write each one
    and record it done; returns the number of items written."""
    from jaxcable.runs._worker import apply

    apply(settings)
    writer = ChunkWriter(path, layout)
    for k, region, values in source.iter_chunks(layout, unit):
        writer.write(k, region, values)
    return sum(layout.plan.items(k) for k in unit)


@contextlib.contextmanager
def _dask_client(target: DaskTarget | None, client):
    if client is not None:
        yield client
        return
    from distributed import Client, LocalCluster

    if target.address is not None:
        with Client(target.address) as c:
            yield c
        return
    with (
        LocalCluster(
            n_workers=target.workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


def _run_dask(source, path, layout, todo, progress: Progress, target, client) -> int:
    from distributed import as_completed

    from jaxcable.runs._worker import JaxSettings

    settings = _jax_settings()
    with _dask_client(target, client) as c:
        # Before anything of jaxcable's reaches a worker: float64 and the compilation cache.
        c.register_plugin(JaxSettings(settings))
        # The chunk source (a few kB: the spec, never the states) as a task of its own, not
        # scattered: Dask cannot recompute scattered data, and a worker killed while it held
        # the only copy (a broadcast that had not reached the other worker yet) cancelled
        # every chunk of the run ("lose scattered data, which can't be recovered"; seen once
        # in the suite's kill test). A task's result is computed again where it is lost. Keys
        # unique to the run: a run after another of the same layout on the same client does
        # not meet the keys the first one is still releasing.
        run = f"jaxcable-{layout.fingerprint[:12]}-{uuid.uuid4().hex[:8]}"
        src = c.submit(_source, source, key=f"{run}-source", pure=False)
        units = _units(source, layout, todo)
        futures = [
            c.submit(_dask_unit, src, str(path), layout, u, settings, key=f"{run}-{u[0]}")
            for u in units
        ]
        done = 0
        try:
            by_key = {fut.key: unit for fut, unit in zip(futures, units, strict=True)}
            for fut in as_completed(futures):
                items = fut.result()  # a task that failed for good raises here
                done += len(by_key[fut.key])
                progress.update(items)
        finally:
            for fut in futures:
                fut.cancel()
    return done


def run_chunks(
    layout: ResultLayout,
    path: str | Path,
    source,
    *,
    what: str,
    overwrite: bool = False,
    progress=True,
    unit: str = "item",
    desc: str | None = None,
    dask: DaskTarget | None = None,
    client=None,
    shard: tuple[int, int] | None = None,
) -> StoreReport:
    r"""Compute the chunked result ``layout`` from ``source`` into the store ``path`` (see the
    module docstring), resuming a store of the same result.

    Args:
        layout: what the result holds (a store of another fingerprint is refused).
        path: the store directory (created, with its parents).
        source: ``iter_chunks(layout, todo)`` yields ``(k, region, {variable: array})``.
        what: the result kind in messages and attribute names (``"sweep"``, ``"study"``).
        overwrite: replace a jaxcable store of another result (never another file or folder).
        progress: ``True`` (a bar on stderr), ``False``, a callable ``fn(done, total)`` or a
            :class:`~jaxcable.runs.progress.Progress`.
        unit, desc: the progress unit and label.
        dask: run the chunks on a Dask cluster (:class:`DaskTarget`); or ``client``: an
            existing ``distributed.Client``.
        shard: ``(K, N)``: only the chunks ``k % N == K`` (a job array without Dask).

    Raises:
        StoreError: ``path`` holds something else, cannot be written, or is in use by another
            run (:class:`~jaxcable.io.store.StoreInUse`), before any work.
    """
    path = Path(path)
    t0 = time.perf_counter()
    if shard is not None and overwrite:
        raise InputError("shard: overwrite would erase the other shards' work; drop it")
    meter = as_progress(progress)
    # Before any lock file: a file or a foreign folder at ``path`` is refused untouched (a
    # store that another run is creating right now is waited for: check_output).
    check_output(path, overwrite=overwrite, expect=layout.format)
    existed = path.exists()
    ours = {e.name for e in path.iterdir()} if existed else set()  # the lock files already there
    with contextlib.ExitStack() as stack:
        stack.enter_context(store_lock(path, "run", shared=shard is not None))
        if shard is not None:
            stack.enter_context(store_lock(path, f"shard-{shard[0]}-of-{shard[1]}"))
        try:
            with store_lock(path, "init", wait=True):
                opened = prepare_store(layout, path, what=what, overwrite=overwrite)
        except Exception:
            # Refused (another result's store, unreadable): leave it as it was, without the
            # lock files this call made.
            remove_lock_files(path, keep=frozenset(ours))
            if not existed and path.exists() and not any(path.iterdir()):
                path.rmdir()
            raise
        layout, plan = opened.layout, opened.layout.plan
        todo = [k for k in opened.todo if shard is None or k % shard[1] == shard[0]]
        left = sum(plan.items(k) for k in opened.todo)
        mine = sum(plan.items(k) for k in todo)
        label = desc or layout.attrs.get(f"{what}_name", what)
        if shard is None:
            meter.start(plan.n_items, plan.n_items - left, unit, label)
        else:  # a shard counts its own chunks
            meter.start(mine, 0, unit, f"{label} [shard {shard[0]}/{shard[1]}]")
        computed = 0
        try:
            if not todo:
                pass
            elif dask is not None or client is not None:
                computed = _run_dask(source, path, layout, todo, meter, dask, client)
            else:
                writer = ChunkWriter(path, layout)  # the store's arrays opened once
                for k, region, values in source.iter_chunks(layout, todo):
                    writer.write(k, region, values)
                    computed += 1
                    meter.update(plan.items(k))
        finally:
            meter.close()
        with store_lock(path, "init", wait=True):
            if finish_store(path):
                remove_lock_files(path)
    return StoreReport(
        path=str(path),
        n_chunks=plan.n_chunks,
        computed=computed,
        skipped=opened.skipped,
        items=sum(plan.items(k) for k in todo),
        seconds=time.perf_counter() - t0,
        repaired=opened.repaired,
    )
