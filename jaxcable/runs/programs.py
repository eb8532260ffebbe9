r"""Traced rollout programs kept on disk (``jax.export``), so that a warm process skips tracing.

JAX's persistent compilation cache skips XLA's compilation of a program it has seen, but not
the tracing and lowering that compute the cache's key: for the study's batch rollout (~18,000
jaxpr equations) those take ~9 s of a warm small study's ~20 s here, in every process (a CLI
run, each Dask worker, each shard). This module keeps the traced and lowered program itself
(``jax.export.Exported``, serialized StableHLO), one file per program, in a folder beside the
compilation cache (``<cache>/jaxcable-programs``); a later process loads it in milliseconds and
compiles it, which the compilation cache then answers.

The key of a program is everything its trace depends on: the source of the package (every
``.py`` file of ``jaxcable``), the JAX and jaxlib versions, the compile options, the tree
structure of the arguments (the static fields of ``Settings`` are in it), each leaf's shape,
dtype and weak type, the devices (platform, kind, ids), and the JAX settings that change what
a trace gives (``jax_enable_x64``, the NumPy promotion rules, the default matmul precision).
Every process runs the batch through the exported program when a store is in use, also the one
that exports it, so a cold and a warm run compute the same program (the tests check that it
equals :func:`jaxcable.recovery.rollout.simulate_batch` bitwise). A file that cannot be read
is exported again; a batch whose program cannot be exported runs as before.

Beside each program the store keeps its compiled executable (``exe/<key>-<host>.pkl``,
:mod:`jax.experimental.serialize_executable`), written by the process that compiled it (or
loaded it from JAX's compilation cache, below), so that a later process skips the lowering
and JAX's compilation-cache lookup too (~0.4 s of the study's rollout, most of it Python
holding the GIL while the main thread reads the study).
An executable that JAX's compilation cache answered is written from the cache's own entry
(the bytes the compiling process serialized, found by the hit's key, recorded in the
compiling thread: :func:`_record_hit_keys`): serialized again after its load it lacks its
kernels (measured: it fails when run with ``NOT_FOUND: Function ... not found``). So a
program traced anew whose compilation the cache still answers (an edit or an upgrade of the
package that leaves the program as it was: a new key, the same HLO) gets its executable kept
too; before, no run ever wrote one and every warm run loaded through the compilation cache
(~0.5 s more of the small study's load). Where the entry cannot be read, nothing is written,
as before. ``<host>`` names the machine's architecture and CPU flags and ``XLA_FLAGS``, so a
cache folder shared by unlike machines never runs another's code. A loaded executable's
first call is awaited and checked; one that fails, or cannot be read, is replaced by the
program's compilation as before.

Loading a kept program is itself ~1.5-3 s for the study's rollout (XLA rebuilding its ~50,000
instructions, not the file's size), so a process that knows what it will run loads it ahead,
in a background thread, while it does other work (:meth:`ProgramStore.expect`): the command
line names its run (the study file's bytes, the overrides and options) before it reads the
study and checks its states, and a hint file (``hints/<digest>.json``) gives the program the
last run of that name used first. A hint is only a guess: the batch's own key decides, and a
program loaded ahead for another key is not used (a stale hint costs a background core's
time, nothing else). Every program is compiled ahead of its first call (``jit(...).lower(...)
.compile()``), loaded ahead or not, so both paths run the same executable.

The store is also the keeper of :mod:`jaxcable.xla` (:meth:`ProgramStore.call`): installed with
``jaxcable.xla.keeping_programs(store)`` (the command line does, for its command), the
top-level calls of the programs made with ``jit_rollout(..., keep=NAME)`` (the public
``accel_limits``, the tuner's safe-pose derivative) run through programs kept the same way,
keyed also by ``NAME`` and the static arguments. Measured (2026-12-24, this project's 2-core
machine): a warm ``jaxcable tune`` of 64 training states 21-25 s against 51-53 s (the
derivative's ~24 s trace, the verdicts' batch rollouts through :meth:`simulate_batch`); the
small study's workspace test ~0.4 s against ~1.3 s.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import pickle
import platform
import tempfile
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from importlib import metadata
from pathlib import Path

import jax
from jax import export
from jax.experimental import serialize_executable

from jaxcable.limits import Limits
from jaxcable.recovery.metrics import Summary
from jaxcable.recovery.rollout import batch_program, batch_rows
from jaxcable.xla import ROLLOUT_OPTIONS, install_keeper, traced

__all__ = ["FOLDER", "ProgramStore", "keep_for_session", "store_for_cache"]

#: The store's folder inside the compilation cache folder.
FOLDER = "jaxcable-programs"

# The output types of the kept programs, for their exported form (a program whose output
# tree holds another type is not kept: it runs as the plain call).
export.register_namedtuple_serialization(Limits, serialized_name="jaxcable.limits.Limits")

#: The format of a kept executable's file (changed: the file is ignored and written again).
EXE_FORMAT = "jaxcable-executable/1"
#: JAX's event for an executable loaded from its persistent compilation cache (whether the
#: cache answered: counted per thread).
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_hits = threading.local()  # the count of that event in each thread, and the last hit's key


def _on_event(event: str, **_) -> None:
    if event == _CACHE_HIT:
        _hits.count = getattr(_hits, "count", 0) + 1


jax.monitoring.register_event_listener(_on_event)


def _record_hit_keys() -> None:
    r"""Record, per thread, the key of the compilation cache's entry that answered (which
    entry: the event above says only that one did). JAX hands it to the function that logs
    the hit (``jax._src.compiler.log_persistent_cache_hit``, private), wrapped here once; its
    log is left as it is (no logger level changed: a notebook's ``logging.basicConfig`` would
    print JAX's DEBUG lines). Without that function no key is recorded, and an executable the
    cache answered is not kept (as before)."""
    try:
        from jax._src import compiler
    except ImportError:
        return
    log = getattr(compiler, "log_persistent_cache_hit", None)
    if log is None or getattr(log, "_jaxcable", False):
        return

    def logged(module_name, cache_key, *args, **kwargs):
        _hits.key = str(cache_key)
        return log(module_name, cache_key, *args, **kwargs)

    logged._jaxcable = True
    compiler.log_persistent_cache_hit = logged


_record_hit_keys()


def _cached_bytes(key: str, backend) -> bytes | None:
    """The serialized executable of the compilation cache's entry ``key`` (JAX's own format:
    compressed compile time and executable), or None where it cannot be read."""
    try:
        from jax._src import compilation_cache

        cache = compilation_cache._get_cache(backend)
        entry = None if cache is None else cache.get(key)
        if entry is None:
            return None
        raw = compilation_cache.decompress_executable(entry)
        return bytes(compilation_cache.extract_executable_and_time(raw)[0])
    except Exception:  # noqa: BLE001 - another JAX's cache: the executable is not kept
        return None


#: JAX settings that change what a trace gives (part of a program's key).
_TRACE_SETTINGS = (
    "jax_enable_x64",
    "jax_numpy_rank_promotion",
    "jax_numpy_dtype_promotion",
    "jax_default_matmul_precision",
)


@functools.cache
def _source_digest() -> str:
    """A digest of the package's source (every ``.py`` file, path and bytes)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.cache
def host_digest() -> str:
    r"""What a compiled executable depends on beyond its program's key: the machine's
    architecture and CPU flags (XLA:CPU compiles for the host's features) and ``XLA_FLAGS``."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    parts = [platform.machine(), platform.processor(), flags, os.environ.get("XLA_FLAGS", "")]
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:16]


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "?"


def program_key(leaves, tree, devices, name=None) -> str:
    """The key of the program of a batch: its arguments' ``leaves`` and ``tree``, on
    ``devices`` (see the module docstring); ``name``: what else its trace depends on (a kept
    program's name and static arguments, :meth:`ProgramStore.call`)."""
    avals = []
    for x in leaves:
        aval = jax.typeof(x)
        avals.append([list(aval.shape), str(aval.dtype), bool(getattr(aval, "weak_type", False))])
    parts = {
        "source": _source_digest(),
        "jax": jax.__version__,
        "jaxlib": _version("jaxlib"),
        "options": sorted(ROLLOUT_OPTIONS.items()),
        "tree": str(tree),
        "avals": avals,
        "devices": [[d.platform, d.device_kind, d.id] for d in devices],
        "settings": [str(getattr(jax.config, name, None)) for name in _TRACE_SETTINGS],
    }
    if name is not None:  # (absent for the batch rollouts: their keys are as before)
        parts["name"] = name
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:40]


class ProgramStore:
    r"""Batch rollouts through exported programs kept in ``folder`` (see the module
    docstring). :meth:`simulate_batch` has :func:`~jaxcable.recovery.rollout.simulate_batch`'s
    signature and results."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        # key -> the compiled call of its exported program (False: not exportable), or the
        # Future of one being loaded ahead (:meth:`expect`)
        self._calls: dict[str, object] = {}
        self._hint: Path | None = None  # where to record the next batch's key (expect)
        self.exported = 0  # programs traced and written by this process
        self.loaded = 0  # programs read from the folder (ahead or not)
        self.ahead = 0  # programs loaded ahead by expect() and then used

    def expect(self, *name) -> bool:
        r"""Start loading, in a background thread, the program that the last run called
        ``name`` (JSON-able parts: a command, a file's digest, options) used first, and record
        the program of this run's first batch under ``name`` for the next one. Returns whether
        a program is being loaded ahead. Never raises for a missing or damaged hint."""
        digest = hashlib.sha256(
            json.dumps([_source_digest(), jax.__version__, *name], default=str).encode()
        ).hexdigest()[:40]
        self._hint = self.folder / "hints" / f"{digest}.json"
        try:
            hint = json.loads(self._hint.read_text())
            key, ids, x64 = str(hint["key"]), list(hint["devices"]), bool(hint["x64"])
        except (OSError, ValueError, KeyError, TypeError):
            return False
        by_id = {d.id: d for d in jax.local_devices()}
        path = self.folder / f"{key}.bin"
        if key in self._calls or not ids or any(i not in by_id for i in ids) or not path.is_file():
            return False
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxcable-program")
        devices = [by_id[i] for i in ids]
        self._calls[key] = pool.submit(_load_ahead, path, self._executable(key), devices, x64)
        pool.shutdown(wait=False)  # the thread ends with its one task
        return True

    def simulate_batch(self, robot, cases, settings, *, devices=None) -> Summary:
        fun, args, n = batch_program(robot, cases, settings, devices=devices)
        # Inside a caller's transform its program decides; a program that could not be
        # exported (False) runs traced.
        call, leaves = False, None
        if not traced(args):
            leaves, tree = jax.tree_util.tree_flatten(args)
            devs = list(fun.mesh.devices.flat) if fun.mesh is not None else [_device(leaves)]
            key = program_key(leaves, tree, devs)
            call = self._calls.get(key)
            if isinstance(call, Future):  # loaded ahead (expect)
                call = _result(call)
                self.loaded += call is not None
                self.ahead += call is not None
            if call is None:
                call = self._program(key, lambda: _export(fun, leaves, tree), devs)
            self._calls[key] = call
            self._record(key, devs)
        out = fun(*args) if call is False else Summary(*call(leaves))
        return batch_rows(out, n)

    def call(self, program, args, kwargs):
        r"""``program.tuned(*args, **kwargs)`` through its kept program (the keeper of
        :func:`jaxcable.xla.keeping_programs`, for the programs made with
        ``jit_rollout(..., keep=NAME)``): the key holds ``NAME``, the static arguments (by
        their ``repr``), the other arguments' tree, shapes and dtypes, and their device. A
        call whose arguments are not all arrays and numbers, or whose program cannot be
        exported, runs as the plain call."""
        found = self.key_of(program, args, kwargs)
        if found is None:  # a leaf that is not an array (a string, an object)
            return program.tuned(*args, **kwargs)
        key, leaves, tree, static, devs = found
        call = self._calls.get(key)
        if call is None:

            def flat(*xs):
                a, kw = jax.tree_util.tree_unflatten(tree, xs)
                return program.fun(*a, **kw, **static)

            call = self._program(key, lambda: export.export(jax.jit(flat))(*leaves), devs)
            self._calls[key] = call
        return program.tuned(*args, **kwargs) if call is False else call(leaves)

    @staticmethod
    def key_of(program, args, kwargs):
        r"""``(key, leaves, tree, static, devices)`` of a call of the kept ``program``
        (:meth:`call`), or None where an argument is not an array or a number. Nothing is
        traced."""
        static = {k: kwargs[k] for k in program.static_argnames if k in kwargs}
        dynamic = {k: v for k, v in kwargs.items() if k not in static}
        leaves, tree = jax.tree_util.tree_flatten((args, dynamic))
        try:
            devs = [_device(leaves)]
            name = [list(program.keep), sorted((k, repr(v)) for k, v in static.items())]
            key = program_key(leaves, tree, devs, name=json.loads(json.dumps(name, default=repr)))
        except (TypeError, ValueError):
            return None
        return key, leaves, tree, static, devs

    def _record(self, key, devices) -> None:
        """Record ``key`` as the program of the run :meth:`expect` named (once)."""
        hint, self._hint = self._hint, None
        if hint is None:
            return
        record = {"key": key, "devices": [d.id for d in devices], "x64": _x64()}
        try:
            if json.loads(hint.read_text()) == record:
                return
        except (OSError, ValueError):
            pass
        _write(hint, json.dumps(record).encode())

    def _executable(self, key) -> Path:
        """Where the compiled executable of the program ``key`` is kept (module docstring)."""
        return self.folder / "exe" / f"{key}-{host_digest()}.pkl"

    def _program(self, key, exported, devices):
        """The compiled call of the program ``key``: its kept executable, else its exported
        program read from the folder, or ``exported()`` (the traced program) written there;
        False where it cannot be exported."""
        exe = self._executable(key)

        def compiled():
            return self._compiled_program(key, exported, devices, exe)

        call = _load_executable(exe, devices, compiled)
        if call is not None:
            self.loaded += 1
            return call
        return compiled()

    def _compiled_program(self, key, exported, devices, exe):
        path = self.folder / f"{key}.bin"
        exp = None
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
            self.loaded += 1
        except FileNotFoundError:
            pass
        except Exception:  # noqa: BLE001 - a damaged or foreign file: export it again
            exp = None
        if exp is None:
            try:
                exp = exported()
                data = exp.serialize()  # (an output tree JAX cannot serialize fails here)
            except Exception:  # noqa: BLE001 - an unexportable program runs as before
                return False
            _write(path, data)
            self.exported += 1
        return _compiled(exp, devices, exe)


def _x64() -> bool:
    return bool(jax.config.jax_enable_x64)


def _result(future: Future):
    """The call a background load gave, or None if it failed (then it is loaded here)."""
    try:
        return future.result()
    except Exception:  # noqa: BLE001 - a program that cannot be loaded ahead is loaded now
        return None


def _load_ahead(path: Path, exe: Path, devices, x64: bool):
    """The compiled call of the program kept at ``path`` (its executable ``exe`` if kept; the
    body of :meth:`expect`'s thread; JAX's settings are per thread, so the run's
    ``jax_enable_x64`` is set here)."""
    with jax.enable_x64(x64):

        def compiled():
            with jax.enable_x64(x64):
                return _compiled(export.deserialize(bytearray(path.read_bytes())), devices, exe)

        call = _load_executable(exe, devices, compiled)
        return compiled() if call is None else call


def _compiled(exp, devices, exe: Path | None = None):
    """``exp`` compiled ahead of its call for ``devices`` (one: the batch's device; several:
    the mesh of :func:`~jaxcable.recovery.rollout.batch_program`), as a call of the flat
    leaves. The compilation cache answers a program compiled before; an executable this
    thread compiled itself is kept at ``exe`` (module docstring)."""
    compiled, shardings, fresh = compile_exported(exp, devices)
    if exe is not None and fresh is not False:
        keep_executable(exe, compiled, None if fresh is True else fresh)

    def call(xs):
        return compiled(*jax.device_put(list(xs), list(shardings)))  # one batched transfer

    return call


def compile_exported(exp, devices):
    """``(compiled, input shardings, fresh)`` of :func:`_compiled`: ``fresh`` is True where
    this thread compiled it, the serialized executable of the compilation cache's entry where
    the cache answered (:func:`_cached_bytes`), False where that entry cannot be read."""
    from jax.sharding import SingleDeviceSharding

    from jaxcable.parallel import batch_mesh

    if len(devices) > 1:
        shardings = exp.in_shardings_jax(batch_mesh(list(devices)))
    else:
        shardings = [SingleDeviceSharding(devices[0])] * len(exp.in_avals)
    specs = [
        jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type, sharding=s)
        for a, s in zip(exp.in_avals, shardings, strict=True)
    ]
    run = jax.jit(exp.call, compiler_options=dict(ROLLOUT_OPTIONS) or None)
    before, _hits.key = getattr(_hits, "count", 0), None
    compiled = run.lower(*specs).compile()
    # The event decides whether the cache answered; the recorded key only says which entry.
    hits, key = getattr(_hits, "count", 0) - before, _hits.key
    if hits == 0:
        return compiled, shardings, True
    raw = _cached_bytes(key, devices[0].client) if hits == 1 and key is not None else None
    return compiled, shardings, False if raw is None else raw


def _serialize(compiled, raw: bytes):
    """``serialize_executable.serialize(compiled)`` with the executable's bytes ``raw`` (those
    of the compilation cache's entry) instead of bytes serialized from the loaded executable:
    that function's body, with its pickler's ``persistent_id`` given ``raw`` (private names of
    jaxlib 0.10; any error means no executable is kept)."""
    from jax._src.lib import xla_client

    base = serialize_executable._JaxPjrtPickler

    class Pickler(base):
        def persistent_id(self, obj):
            if isinstance(obj, xla_client.LoadedExecutable):
                return ("exec", raw)
            return super().persistent_id(obj)

    unloaded = getattr(compiled._executable, "_unloaded_executable", None)
    if unloaded is None or compiled._params.const_args:
        raise ValueError("not serializable")
    args_info_flat, in_tree = jax.tree_util.tree_flatten(compiled.args_info)
    with io.BytesIO() as f:
        Pickler(f).dump((unloaded, args_info_flat, compiled._no_kwargs))
        return f.getvalue(), in_tree, compiled.out_tree


def keep_executable(exe: Path, compiled, raw: bytes | None = None) -> None:
    """Write ``compiled`` to ``exe``: compiled by this process, or (``raw``) loaded from the
    compilation cache's entry whose executable ``raw`` is; nothing where it cannot be
    serialized."""
    try:
        if raw is None:
            data, in_tree, out_tree = serialize_executable.serialize(compiled)
        else:
            data, in_tree, out_tree = _serialize(compiled, raw)
        payload = pickle.dumps((EXE_FORMAT, data, in_tree, out_tree))
    except Exception:  # noqa: BLE001 - not serializable here: the program is compiled again
        return
    _write(exe, payload)


def _load_executable(exe: Path, devices, compiled):
    """The call of the executable kept at ``exe`` for ``devices``, or None where there is none
    or it cannot be loaded. Its first call is awaited: where it fails (an executable that
    loads but cannot run), the file is dropped and ``compiled()`` (the program's compilation)
    answers that call and the later ones."""
    try:
        fmt, data, in_tree, out_tree = pickle.loads(exe.read_bytes())
        if fmt != EXE_FORMAT:
            return None
        loaded = serialize_executable.deserialize_and_load(
            data, in_tree, out_tree, execution_devices=list(devices)
        )
        shardings = list(loaded.input_shardings[0])
    except FileNotFoundError:
        return None
    except Exception:  # noqa: BLE001 - a damaged, foreign or stale file: compiled again
        return None
    state: dict = {}
    lock = threading.Lock()

    def call(xs):
        with lock:
            run = state.get("call")
            if run is None:
                try:
                    out = loaded(*jax.device_put(list(xs), list(shardings)))
                    jax.block_until_ready(out)
                except jax.errors.JaxRuntimeError:
                    exe.unlink(missing_ok=True)  # our own file: it is written again
                    state["call"] = compiled()
                    return state["call"](xs)
                state["call"] = lambda xs_: loaded(*jax.device_put(list(xs_), list(shardings)))
                return out
        return run(xs)

    return call


def _device(leaves):
    for x in leaves:
        devices = getattr(x, "devices", None)
        if devices is not None:
            return next(iter(devices()))
    return jax.local_devices()[0]


def _export(fun, leaves, tree):
    """``fun`` as an exported program of the flat ``leaves`` (sharded as ``fun.mesh`` shards
    the batch: the cases' leaves along their first axis, the rest replicated)."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    def flat(*xs):
        return tuple(jax.tree_util.tree_leaves(fun(*jax.tree_util.tree_unflatten(tree, xs))))

    if fun.mesh is None:
        return export.export(jax.jit(flat))(*leaves)
    robot, cases, _ = jax.tree_util.tree_unflatten(tree, leaves)
    lo = len(jax.tree_util.tree_leaves(robot))
    hi = lo + len(jax.tree_util.tree_leaves(cases))
    specs = tuple(
        NamedSharding(fun.mesh, P("batch") if lo <= i < hi else P()) for i in range(len(leaves))
    )
    jitted = jax.jit(flat, in_shardings=specs, out_shardings=NamedSharding(fun.mesh, P("batch")))
    return export.export(jitted)(*leaves)


def _write(path: Path, data) -> None:
    """Write ``data`` to ``path`` atomically (a process that reads it sees all or nothing)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(bytes(data))
        os.replace(tmp, path)
    except OSError:  # a folder this process cannot write: the program is not kept
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


@functools.cache
def _store(folder: str) -> ProgramStore:
    return ProgramStore(folder)


def store_for_cache() -> ProgramStore | None:
    """The store of this process's compilation cache folder (one per folder and process), or
    None without a compilation cache (then batches are traced as usual)."""
    folder = jax.config.jax_compilation_cache_dir
    if not folder:
        return None
    return _store(str(Path(folder) / FOLDER))


def keep_for_session() -> ProgramStore | None:
    """Install the store of this process's compilation cache folder (:func:`store_for_cache`)
    as the keeper of traced programs for the rest of the process, as the command line installs
    it for a command: a notebook's or an interactive session's top-level rollouts and
    derivatives then load the programs that earlier runs sharing that folder kept (a command's,
    a test session's) instead of tracing and compiling them. Returns the store; without a
    compilation cache it installs nothing and returns None."""
    store = store_for_cache()
    if store is not None:
        install_keeper(store)
    return store
