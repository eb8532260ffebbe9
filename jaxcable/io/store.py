r"""Chunked, resumable Zarr stores, one machinery for every result kind.

A store is an ordinary Zarr (v3) group that ``xarray.open_dataset(path, engine="zarr")``
reads with no warning: its variables, coordinates and attributes are those of the result's
:class:`~jaxcable.chunks.ResultLayout` (nested attributes as JSON strings, so that
``ds.to_netcdf()`` works too). How it is written:

* **Chunk by chunk.** Zarr chunks are the result's chunks, so each is written exactly once;
  so are coordinates too big to hold whole (a study's per-state ``r_fail``, ``v_fail``, ...,
  given as :class:`~jaxcable.studies.states.StateColumn`): created empty, chunked like the
  result along their dimensions, each chunk of them written by the first chunk of its rows
  (index 0 along the other dimensions: :func:`chunk_coords`), and listed in the resume
  group's ``coords_per_chunk`` attribute. A resume record (``_jaxcable/chunk_done``, a
  sub-group that the dataset view does not show) is set after a chunk's data is on disk.
  Killed at any moment, the same call resumes at the first chunk not recorded, and the
  finished store is identical to one written in one run.
* **Verified on resume.** A chunk recorded as done whose data files are missing (deleted,
  or never flushed) is computed again, not trusted.
* **Consolidated when finished**, so that readers open it in one request and without warning.
* **Nothing else is ever overwritten.** A path that exists must be a store of the same result
  (resumed), an empty directory, or, with ``overwrite=True``, a jaxcable store (recognised by
  its own metadata, and holding nothing but its own arrays); any other file or folder is
  refused, before any work starts (:func:`check_output`).

This module only reads and writes (:func:`prepare_store`, :func:`write_chunk`,
:func:`finish_store`, :func:`store_lock`, :func:`open_result`); running chunks (where, in which
order, with which progress, on which workers) is :mod:`jaxcable.runs`. :func:`open_sweep` and
:func:`open_study` open the finished results; single rollouts are written by
:func:`write_dataset`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np

from jaxcable.chunks import Plan, ResultLayout, decode_attr, encode_attrs
from jaxcable.errors import StoreError
from jaxcable.maps.dataset import FORMAT as SWEEP_FORMAT
from jaxcable.studies.engine import FORMAT as STUDY_FORMAT
from jaxcable.studies.states import StateColumn

__all__ = [
    "StoreReport",
    "SweepReport",
    "check_output",
    "is_store",
    "store_format",
    "OpenedStore",
    "prepare_store",
    "write_chunk",
    "ChunkWriter",
    "chunk_coords",
    "chunks_done",
    "finish_store",
    "store_lock",
    "remove_lock_files",
    "StoreInUse",
    "open_result",
    "read_variables",
    "write_dataset",
    "write_group",
    "open_sweep",
    "open_study",
    "decode_planning",
    "PROGRESS_GROUP",
    "LOCK_PREFIX",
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


#: Kept for 0.1 callers: the report of :func:`jaxcable.runs.run_sweep`.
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


#: Lock files of the run layer (``flock``; :func:`store_lock`) live in the store directory and
#: are the store's own: they never make it foreign.
LOCK_PREFIX = ".jaxcable-"


#: zarr-python warns about files it does not know when it lists a group (our lock files);
#: they are the run layer's, and known.
_LOCK_WARNING = r"Object at \.jaxcable-.*\.lock is not recognized"


@contextlib.contextmanager
def _quiet_locks():
    from zarr.errors import ZarrUserWarning

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_LOCK_WARNING, category=ZarrUserWarning)
        yield


def _own_lock(name: str) -> bool:
    return name.startswith(LOCK_PREFIX) and name.endswith(".lock")


def _has_lock_files(path: Path) -> bool:
    """Whether the folder ``path`` holds the lock files of a jaxcable run."""
    return path.is_dir() and any(_own_lock(e.name) for e in path.iterdir())


def _foreign_entries(path: Path) -> list[str]:
    """Entries of a store directory that are not its own (Zarr metadata, arrays, groups)."""
    foreign = []
    for entry in path.iterdir():
        if entry.name == "zarr.json" or _own_lock(entry.name):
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
    parent is a file or cannot be written.

    A store that another run is creating right now (a shard started at the same moment: its
    lock files are in the folder, and it holds the ``init`` lock while the store is half made)
    is waited for, then checked again: the library's run and the CLI's early check alike."""
    path = Path(path)
    try:
        return _check_output(path, overwrite, expect)
    except StoreError:
        if not _has_lock_files(path):
            raise
        with store_lock(path, "init", wait=True):
            return _check_output(path, overwrite, expect)


def _check_output(path: Path, overwrite: bool, expect: str | None) -> str:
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
        if not any(not _own_lock(e.name) for e in path.iterdir()):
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
    """Delete a jaxcable store's data (checked by :func:`check_output`: nothing foreign
    inside); the lock files stay (a lock held by this process must outlive the data)."""
    if not is_store(path) or _foreign_entries(path):
        raise StoreError(f"{path}: not a jaxcable store; refusing to delete it")
    for entry in path.iterdir():
        if _own_lock(entry.name):
            continue
        if entry.is_dir():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def remove_lock_files(path: str | Path, keep: frozenset[str] = frozenset()) -> None:
    r"""Remove the run layer's lock files (but those named in ``keep``) from the store at
    ``path``: called by the run that consolidated it, while it still holds its locks, so that
    a finished store holds nothing but Zarr's own files, and by a refused run for the locks
    it made itself."""
    for entry in Path(path).iterdir():
        if _own_lock(entry.name) and entry.name not in keep:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()


class StoreInUse(StoreError):
    """Another process holds the store's lock (a second run on a store in use)."""


@contextlib.contextmanager
def store_lock(path: str | Path, name: str = "run", *, shared: bool = False, wait: bool = False):
    r"""Hold the store's lock ``name`` (an advisory ``flock`` on ``path/.jaxcable-NAME.lock``)
    for the duration of the ``with`` block: exclusive, or ``shared`` (several holders). Without
    ``wait``, a lock held by another process raises :class:`StoreInUse` at once. A process
    that dies releases its locks (no stale lock to clean up). Works between processes of one
    host and on file systems with working ``flock`` (local disks; most cluster file systems
    with their lock daemon)."""
    import fcntl

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    lock = path / f"{LOCK_PREFIX}{name}.lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
        try:
            fcntl.flock(fd, mode | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            raise StoreInUse(
                f"{path}: in use by another run (its {name} lock is held)",
                fix="wait for it to finish, or choose another path",
                cli_fix="wait for it to finish (or stop it), or choose another --out",
            ) from None
        yield
    finally:
        os.close(fd)


def _create(path: Path, layout: ResultLayout):
    r"""Create the store of ``layout`` at ``path`` (a new or emptied folder): its arrays at
    once, through zarr's asynchronous API. One after the other (~90 arrays in a study), each
    creation was a round trip to zarr's event loop thread, which waits for the interpreter
    while other threads hold it (the command line loads a program and imports modules ahead).
    Measured for the small study: 0.17-0.18 against 0.20-0.24 s alone, 0.7-1.0 against
    1.3-1.4 s in a warm command-line run (BENCHMARKS.md, "tenth stop"). The files are those
    of the serial creation, byte for byte (compared on the small study's store)."""
    import zarr
    from zarr.core.sync import sync

    return zarr.Group(sync(_create_all(path, layout)))


#: A chunk of at most this many bytes is stored raw, not compressed: its file takes one block
#: of the file system (4 KiB) either way, so compression saves no disk, and it cost ~30 % of a
#: chunk's write (zstd through zarr's codec pipeline: ~0.2 ms of a ~0.6 ms file write, for the
#: ~80 files of each chunk of a study; the small study's 16-state chunks are 16-128 bytes).
RAW_CHUNK_BYTES = 4096


def _compressors(chunks, dtype):
    """zarr's ``compressors`` for an array of ``chunks`` of ``dtype``: none for a chunk of at
    most :data:`RAW_CHUNK_BYTES`, else zarr's default (zstd)."""
    size = int(np.prod(chunks)) * np.dtype(dtype).itemsize
    return None if size <= RAW_CHUNK_BYTES else "auto"


async def _create_all(path: Path, layout: ResultLayout):
    from zarr.api import asynchronous as zarr_async

    # mode "a", not "w": "w" would delete the run layer's lock files, held while we write.
    group = await zarr_async.open_group(store=str(path), mode="a", zarr_format=3)
    group = await group.update_attributes(encode_attrs(layout.all_attrs()))
    coord_names = []
    per_chunk = []
    arrays = {}  # name -> create_array's arguments
    values_of = {}  # coordinate -> its values (written whole here)
    for name, (dims, values, attrs) in layout.coords.items():
        if name not in dims:
            coord_names.append(name)
        if isinstance(values, StateColumn):  # written by the chunks (write_chunk)
            chunks = _coord_chunks(layout, dims, values.shape)
            arrays[name] = dict(
                shape=values.shape,
                chunks=chunks,
                dtype=values.dtype,
                fill_value=values.fill,
                dimension_names=list(dims),
                attributes=encode_attrs(attrs),
                compressors=_compressors(chunks, values.dtype),
            )
            per_chunk.append(name)
            continue
        values = np.asarray(values)
        if values.dtype.kind in "UO":  # labels: zarr's variable-length strings
            values = values.astype(object)
        arrays[name] = dict(
            shape=values.shape,
            dtype=str if values.dtype.kind == "O" else values.dtype,
            dimension_names=list(dims),
            attributes=encode_attrs(attrs),
        )
        values_of[name] = values
    for name, var in layout.variables.items():
        attrs = dict(var.attrs)
        if coord_names:
            attrs["coordinates"] = " ".join(coord_names)
        arrays[name] = dict(
            shape=layout.plan.shape,
            chunks=layout.plan.chunk,
            dtype=var.dtype,
            fill_value=var.fill,
            dimension_names=list(layout.dims),
            attributes=encode_attrs(attrs),
            compressors=_compressors(layout.plan.chunk, var.dtype),
        )
    made = await _all(group.create_array(n, **kw) for n, kw in arrays.items())
    made = dict(zip(arrays, made, strict=True))
    await _all(_writing(made[n]).setitem(..., v) for n, v in values_of.items())
    progress = await group.create_group(PROGRESS_GROUP, attributes={"coords_per_chunk": per_chunk})
    await progress.create_array(
        "chunk_done",
        shape=(layout.plan.n_chunks,),
        chunks=(1,),
        dtype=bool,
        fill_value=False,
        attributes={"long_name": "chunk written completely (resume record)"},
    )
    return group


async def _all(awaitables) -> list:
    """The results of ``awaitables``, run concurrently. Returns when every one has ended (none
    is left running), then raises the first failure, if any."""
    import asyncio

    done = await asyncio.gather(*awaitables, return_exceptions=True)
    failed = [d for d in done if isinstance(d, BaseException)]
    if failed:
        raise failed[0]
    return done


def _writing(arr):
    """``arr`` set to write every chunk, also one equal to the fill value: resume checks that a
    done chunk's files exist (the setting is per handle, not stored: zarr's default skips
    such chunks)."""
    return arr.with_config({"write_empty_chunks": True})


def _coord_chunks(layout: ResultLayout, dims, shape) -> tuple[int, ...]:
    """A per-chunk coordinate's Zarr chunks: the result's along its dimensions, whole along its
    own (``axis``)."""
    chunk = dict(zip(layout.dims, layout.plan.chunk, strict=True))
    return tuple(chunk.get(d, n) for d, n in zip(dims, shape, strict=True))


def chunk_coords(layout: ResultLayout, k: int) -> tuple[str, ...]:
    r"""The coordinates that chunk ``k`` writes (:func:`write_chunk`): those made chunk by
    chunk (:class:`~jaxcable.studies.states.StateColumn`) whose rows chunk ``k`` is the first
    to cover (index 0 along every dimension they do not have), so that each of their Zarr
    chunks has one writer."""
    idx = dict(zip(layout.dims, np.unravel_index(k, layout.plan.grid), strict=True))
    return tuple(
        name
        for name, (dims, values, _) in layout.coords.items()
        if isinstance(values, StateColumn)
        and all(int(i) == 0 for d, i in idx.items() if d not in dims)
    )


def _coords_per_chunk(group) -> frozenset[str]:
    """The coordinates this store's chunks write (none in a store of 0.3: written whole)."""
    return frozenset(group[PROGRESS_GROUP].attrs.get("coords_per_chunk", ()))


def _read_done(path: Path, arr) -> np.ndarray:
    r"""The resume record ``arr`` of the store at ``path`` as bools, read from its files: one
    per done chunk (:func:`write_chunk` writes True, one Zarr chunk per result chunk; nothing
    writes False), so that a fresh record of 10^5 chunks reads at once (Zarr asks for every
    absent chunk: ~0.2 ms each)."""
    n = int(arr.shape[0])
    if tuple(arr.chunks) != (1,):
        return np.asarray(arr[...], bool)
    try:
        names = os.listdir(Path(path) / PROGRESS_GROUP / "chunk_done" / "c")
    except FileNotFoundError:
        names = []
    done = np.zeros(n, bool)
    idx = [int(name) for name in names if name.isdigit()]
    done[[i for i in idx if i < n]] = True
    return done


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
        warnings.filterwarnings("ignore", message=_LOCK_WARNING, category=ZarrUserWarning)
        zarr.consolidate_metadata(str(path))


def _chunk_present(path: Path, layout: ResultLayout, k: int, per_chunk=frozenset()) -> bool:
    """Whether every variable's file of chunk ``k`` exists (Zarr v3 default chunk keys), and
    those of the coordinates it writes."""
    idx = np.unravel_index(k, layout.plan.grid)
    key = "/".join(["c", *(str(int(i)) for i in idx)])
    if not all((path / name / key).is_file() for name in layout.variables):
        return False
    at = dict(zip(layout.dims, idx, strict=True))
    for name in set(chunk_coords(layout, k)) & per_chunk:
        dims = layout.coords[name][0]
        ckey = "/".join(["c", *(str(int(at.get(d, 0))) for d in dims)])
        if not (path / name / ckey).is_file():
            return False
    return True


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
    want = layout.attrs.get("dtype")
    have = attrs.get("dtype", "float64")  # stores written before the dtype was recorded
    if want is not None and have != want:
        raise StoreError(
            f"{path}: holds a {have} {what}, not a {want} one: a resumed run keeps the dtype "
            "it started with",
            fix=f"choose another path, resume with dtype={have!r}, or pass overwrite=True to "
            "replace it",
            cli_fix=f"choose another --out, resume with --dtype {have}, or pass --overwrite to "
            "replace it",
        )
    if attrs.get("fingerprint") != layout.fingerprint:
        name = attrs.get(f"{what}_name") or attrs.get("title", "?")
        source = attrs.get(f"{what}_source") or "Python"
        # A script without float64 computes its states and safe poses in float32: they differ
        # from a float64 run's in the last digits, and so does the fingerprint.
        x64 = "" if _x64_enabled() else "enable float64 first (jax_enable_x64: it is off here), "
        raise StoreError(
            f"{path}: holds a different {what} ('{name}' from {source}): the robot, the "
            "grid, the states or the variants differ",
            fix=f"{x64}choose another path or pass overwrite=True to replace it",
            cli_fix="choose another --out or pass --overwrite to replace it",
        )
    chunk = tuple(decode_attr(attrs, "chunk_shape"))
    if chunk != layout.plan.chunk:
        layout = dataclasses.replace(layout, plan=Plan(shape=layout.plan.shape, chunk=chunk))
    # How the run that made the store computed its chunks (a study's rollout batch size): a
    # resume computes the rest the same way (not part of the fingerprint: values agree to
    # rounding whatever the batch size).
    kept = {k: attrs[k] for k in _RUN_ATTRS if k in attrs and k in layout.attrs}
    if kept:
        layout = dataclasses.replace(layout, attrs={**layout.attrs, **kept})
    return group, done_arr, layout


#: Attributes of how a store was computed that a resume takes from the store
#: (:func:`_open_existing`): a failure study's rollout batch size.
_RUN_ATTRS = ("batch_states",)


def _x64_enabled() -> bool:
    import jax

    return bool(jax.config.jax_enable_x64)


@dataclasses.dataclass(frozen=True)
class OpenedStore:
    r"""A store ready to receive chunks (:func:`prepare_store`): its ``layout`` (a resumed
    store keeps its own chunks), the chunks still ``todo``, those already present
    (``skipped``, verified) and those ``repaired`` (recorded as done, data missing)."""

    path: Path
    layout: ResultLayout
    todo: tuple[int, ...]
    skipped: int
    repaired: int


def prepare_store(
    layout: ResultLayout, path: str | Path, *, what: str, overwrite: bool = False
) -> OpenedStore:
    r"""Create the store ``path`` for ``layout``, or open a store of the same result to resume
    it (a store of another fingerprint is refused; ``overwrite`` replaces a jaxcable store of
    another result, never another file or folder), and verify its resume record.

    Raises:
        StoreError: ``path`` holds something else, or cannot be written (before any work).
    """
    path = Path(path)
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
    done = _read_done(path, done_arr)
    per_chunk = _coords_per_chunk(group)
    repaired = 0
    for k in np.flatnonzero(done):
        if not _chunk_present(path, layout, int(k), per_chunk):
            done[k] = False
            repaired += 1
    todo = tuple(int(k) for k in np.flatnonzero(~done))
    return OpenedStore(path, layout, todo, layout.plan.n_chunks - len(todo), repaired)


def write_chunk(path: str | Path, layout: ResultLayout, k: int, region, values: dict) -> None:
    r"""Write chunk ``k`` (``values``: variable -> array of the region's shape, and the rows of
    the coordinates it writes, :func:`chunk_coords`) into the store at ``path``, then record it
    done. Any process may call it for its own chunks (each chunk is its own Zarr chunk in every
    variable, coordinate written and the resume record, so writers never share a file).
    Coordinates the store holds whole (stores of 0.3) are not written again. A process that
    writes many chunks keeps one :class:`ChunkWriter` instead (the same writes)."""
    ChunkWriter(path, layout).write(k, region, values)


class ChunkWriter:
    r""":func:`write_chunk` for many chunks of the store at ``path``, with its arrays opened
    once, at the first write: opening a study chunk's ~80 arrays (reading each one's metadata)
    was a third of the time of every chunk's write."""

    def __init__(self, path: str | Path, layout: ResultLayout):
        self.path, self.layout = Path(path), layout
        self._arrays = None  # variable, coordinate written per chunk -> its zarr AsyncArray
        self._per_chunk = frozenset()  # those coordinates (_coords_per_chunk)

    def write(self, k: int, region, values: dict) -> None:
        """Write chunk ``k`` (as :func:`write_chunk`), then record it done."""
        from zarr.core.sync import sync

        if self._arrays is None:
            sync(self._open())
        layout = self.layout
        own = set(chunk_coords(layout, k)) & self._per_chunk
        at = dict(zip(layout.dims, region, strict=True))
        writes = []
        for name, value in values.items():
            if name in layout.variables:
                writes.append((name, region, value))
            elif name in own:
                sel = tuple(at.get(d, slice(None)) for d in layout.coords[name][0])
                writes.append((name, sel, value))
            elif name not in layout.coords:
                raise StoreError(f"{self.path}: chunk {k} gives {name!r}, not part of this result")
        sync(self._write_all(writes))
        # Only after the data is on disk.
        sync(self._write_all([(_DONE, (slice(k, k + 1),), np.ones(1, bool))]))

    async def _write_all(self, writes) -> None:
        r"""Every ``(array name, selection, value)`` of ``writes`` at once, through zarr's
        asynchronous API (the chunks written concurrently; a study chunk's ~80 variables one
        after the other took ~0.16 s)."""
        await _all(self._arrays[name].setitem(sel, value) for name, sel, value in writes)

    async def _open(self) -> None:
        import asyncio

        from zarr.api import asynchronous as zarr_async

        group = await zarr_async.open_group(store=str(self.path), mode="r+")
        progress = await group.getitem(PROGRESS_GROUP)
        self._per_chunk = frozenset(progress.attrs.get("coords_per_chunk", ()))
        names = [*self.layout.variables, *(c for c in self.layout.coords if c in self._per_chunk)]
        arrays = await asyncio.gather(*(group.getitem(n) for n in names))
        done = await progress.getitem("chunk_done")
        self._arrays = {
            **{n: _writing(a) for n, a in zip(names, arrays, strict=True)},
            _DONE: _writing(done),
        }


#: The resume record's key among a :class:`ChunkWriter`'s arrays.
_DONE = f"{PROGRESS_GROUP}/chunk_done"


def chunks_done(path: str | Path) -> np.ndarray:
    """The resume record of the store at ``path`` (bool per chunk)."""
    import zarr

    group = zarr.open_group(str(path), mode="r")
    return _read_done(Path(path), group[PROGRESS_GROUP]["chunk_done"])


def finish_store(path: str | Path) -> bool:
    """Consolidate the store at ``path`` if every chunk is done; returns whether it was."""
    complete = bool(chunks_done(path).all())
    if complete:
        _consolidate(Path(path))
    return complete


def _checked_group(path: Path, fmt: str, what: str, require_complete: bool):
    r"""The Zarr group of the store at ``path`` after the checks of :func:`open_result`."""
    import zarr

    found = store_format(path)
    if found is None:
        raise StoreError(
            f"{path}: not a jaxcable store",
            fix=f"write one with jaxcable.runs.run_{what}(...)",
            cli_fix=f"write one with `jaxcable {what} CONFIG --out {path}`",
        )
    if found != fmt:
        raise StoreError(f"{path}: a {found} store, not a {fmt} store")
    try:
        group = zarr.open_group(str(path), mode="r")
        done = _read_done(path, group[PROGRESS_GROUP]["chunk_done"])
    except Exception as err:  # noqa: BLE001 - a damaged store is one clear error
        raise StoreError(f"{path}: a damaged jaxcable store ({type(err).__name__})") from None
    complete = bool(done.all())
    if require_complete and not complete:
        raise StoreError(
            f"{path}: incomplete {what} ({int(done.sum())} of {done.size} chunks)",
            fix=f"run the same run_{what} call again to finish it",
            cli_fix=f"run the same `jaxcable {what}` command again to finish it",
        )
    return group


def open_result(path: str | Path, fmt: str, what: str, *, require_complete: bool = True):
    r"""Open a store of format ``fmt`` as an :class:`xarray.Dataset` (lazy).

    Raises:
        StoreError: not a store of this kind, or (``require_complete``) chunks are missing.
    """
    import xarray as xr

    path = Path(path)
    _checked_group(path, fmt, what, require_complete)
    consolidated = (path / "zarr.json").is_file() and "consolidated_metadata" in json.loads(
        (path / "zarr.json").read_text()
    )
    with _quiet_locks():
        return xr.open_dataset(path, engine="zarr", consolidated=consolidated)


def read_variables(
    path: str | Path, fmt: str, what: str, names, *, optional=(), require_complete: bool = True
) -> tuple[dict, dict]:
    r"""The variables ``names`` of a store of format ``fmt``, read whole with Zarr alone:
    ``({name: (dimension names, NumPy array)}, the store's attributes)``, the values that
    :func:`open_result`'s dataset holds for these variables (xarray decodes nothing in a
    store's arrays: the same dtypes and values, checked in tests/test_runs.py). For the
    command line's short reports after a run, which then need neither xarray nor pandas (~1 s
    of imports on this project's 2-core machine). Checked as :func:`open_result`; the
    variables ``optional`` are read where the store holds them (absent from the result
    where not).

    Raises:
        StoreError: as :func:`open_result`, or a variable the store does not hold.
    """
    path = Path(path)
    group = _checked_group(path, fmt, what, require_complete)
    out = {}
    for name in [*names, *optional]:
        try:
            arr = group[name]
        except KeyError:
            if name in optional:
                continue
            raise StoreError(f"{path}: no variable {name!r} in this {what} store") from None
        out[name] = (tuple(arr.metadata.dimension_names), np.asarray(arr[...]))
    return out, dict(group.attrs)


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


def open_sweep(path: str | Path, *, require_complete: bool = True):
    r"""Open a sweep store as an :class:`xarray.Dataset` (lazy).

    Raises:
        StoreError: not a jaxcable sweep store, or (``require_complete``) chunks are missing.
    """
    return open_result(path, SWEEP_FORMAT, "sweep", require_complete=require_complete)


# --------------------------------------------------------------------------- failure studies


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


def write_group(ds, path: str | Path, group: str) -> None:
    r"""Write a small dataset as the sub-group ``group`` of the store at ``path`` (kept
    trajectories), then consolidate the store's metadata again."""
    ds.to_zarr(Path(path), group=group, mode="w", consolidated=False, zarr_format=3)
    _consolidate(Path(path))
