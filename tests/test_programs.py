"""Traced rollout programs kept on disk (jaxcable.runs.programs): a batch through the store
equals simulate_batch bitwise, whether its program was exported by this process or loaded
from the folder, or loaded ahead from a run's hint; the key changes with everything a trace
depends on; a damaged file is exported again, a damaged or stale hint is ignored. The
programs kept through jaxcable.xla's keeper (accel_limits, the tuner's derivative) are the
plain call bitwise, named by what their closures capture, and kept only while a keeper is
installed (the command line's command)."""

import dataclasses
import json
import shutil
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable.io.study_file import load_study
from jaxcable.recovery.types import planning_settings
from jaxcable.runs import programs
from jaxcable.runs.programs import ProgramStore, program_key

SMALL = Path(__file__).resolve().parent.parent / "sweeps" / "failure_study_small.toml"


@pytest.fixture(scope="module")
def batch():
    """16 states of the small study (one of its chunks), the variant as data: the program
    tests/test_verdict.py compiles too."""
    spec = load_study(SMALL).spec
    cases = spec.states.take(np.arange(16)).cases(jnp.float64)
    settings = planning_settings(spec.settings, "iterative", among=spec.planning)
    return spec.robot, cases, settings


def _equal(a, b):
    for name, x, y in zip(a._fields, a, b, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), name


def test_stored_programs_give_simulate_batch_bitwise(batch, tmp_path):
    ref = jc.simulate_batch(*batch)
    first = ProgramStore(tmp_path)
    assert first.expect("study", "a file's digest") is False  # a named run: no hint yet
    out = first.simulate_batch(*batch)
    assert (first.exported, first.loaded) == (1, 0)
    files = list(tmp_path.glob("*.bin"))
    assert len(files) == 1 and files[0].stat().st_size > 0
    _equal(out, ref)
    # A second call in the process reuses the program.
    _equal(first.simulate_batch(*batch), ref)
    assert first.exported == 1
    # The run recorded its first program under its name.
    (hint,) = (tmp_path / "hints").glob("*.json")
    record = json.loads(hint.read_text())
    assert record["key"] == files[0].stem and record["devices"] == [_device_id(batch)]
    # Another process (a new store on the same folder) loads it instead of tracing; a run of
    # the same name loads it ahead, in a background thread, then uses it.
    second = ProgramStore(tmp_path)
    assert second.expect("study", "a file's digest") is True
    _equal(second.simulate_batch(*batch), ref)
    assert (second.exported, second.loaded, second.ahead) == (0, 1, 1)
    _equal(second.simulate_batch(*batch), ref)  # kept: not loaded again
    assert (second.loaded, second.ahead) == (1, 1)
    assert ProgramStore(tmp_path).expect("study", "another file") is False  # no hint
    # A stale hint (a program of another key) is loaded ahead but not used, then rewritten.
    shutil.copy(files[0], tmp_path / "0000.bin")
    hint.write_text(json.dumps({**record, "key": "0000"}))
    stale = ProgramStore(tmp_path)
    assert stale.expect("study", "a file's digest") is True
    _equal(stale.simulate_batch(*batch), ref)
    assert (stale.exported, stale.loaded, stale.ahead) == (0, 1, 0)
    assert json.loads(hint.read_text()) == record
    # A damaged hint, or one naming a missing program or device, loads nothing ahead.
    for text in (
        "{",
        json.dumps({**record, "key": "missing"}),
        json.dumps({**record, "devices": [99]}),
    ):
        hint.write_text(text)
        assert ProgramStore(tmp_path).expect("study", "a file's digest") is False, text
    # A damaged file is exported again (and replaced), once its compiled executable is gone
    # too (while it is kept, the executable answers: below).
    shutil.rmtree(tmp_path / "exe", ignore_errors=True)
    files[0].write_bytes(b"not a program")
    third = ProgramStore(tmp_path)
    _equal(third.simulate_batch(*batch), ref)
    assert (third.exported, third.loaded) == (1, 0)
    assert files[0].stat().st_size > 100


def test_a_batch_rollout_runs_through_the_installed_keeper(batch, tmp_path):
    from jaxcable import xla

    ref = jc.simulate_batch(*batch)
    store = ProgramStore(tmp_path)
    with xla.keeping_programs(store):
        out = jc.simulate_batch(*batch)  # the library's entry, as the tuner's verdicts call it
    assert (store.exported, store.loaded) == (1, 0)
    _equal(out, ref)
    jc.simulate_batch(*batch)  # no keeper: the plain program
    assert (store.exported, store.loaded) == (1, 0)


def _device_id(batch):
    return next(iter(batch[1].r_fail.devices())).id


def test_the_key_changes_with_what_the_trace_depends_on(batch):
    robot, cases, settings = batch
    dev = jax.local_devices()[:1]

    def key(*args, devices=dev):
        leaves, tree = jax.tree_util.tree_flatten(args)
        return program_key(leaves, tree, devices)

    base = key(robot, cases, settings)
    assert key(robot, cases, settings) == base  # deterministic
    other = {
        "a static setting": key(robot, cases, dataclasses.replace(settings, duration=1.0)),
        "the batch's length": key(robot, jax.tree_util.tree_map(lambda x: x[:8], cases), settings),
        "a dtype": key(
            robot,
            dataclasses.replace(cases, r_fail=cases.r_fail.astype(jnp.float32)),
            settings,
        ),
        "a weak type": key(
            robot,
            cases,
            dataclasses.replace(settings, kp_line=jnp.asarray(settings.kp_line, jnp.float64)),
        ),
        "the devices": key(robot, cases, settings, devices=[]),
    }
    for what, k in other.items():
        assert k != base, what
    # A change of a float's value (a leaf) is data: the same program.
    assert key(robot, cases, dataclasses.replace(settings, kp_line=settings.kp_line * 2)) == base


def test_source_changes_change_the_key(monkeypatch, batch):
    robot, cases, settings = batch
    leaves, tree = jax.tree_util.tree_flatten((robot, cases, settings))
    dev = jax.local_devices()[:1]
    base = program_key(leaves, tree, dev)
    monkeypatch.setattr(programs, "_source_digest", lambda: "another tree")
    assert program_key(leaves, tree, dev) != base


def test_the_store_follows_the_compilation_cache(tmp_path):
    # (JAX fixes its cache folder at the first compilation: changing the setting here only
    # changes what the store reads.)
    before = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert programs.store_for_cache() is None
        jax.config.update("jax_compilation_cache_dir", str(tmp_path))
        store = programs.store_for_cache()
        assert store.folder == tmp_path / programs.FOLDER
        assert programs.store_for_cache() is store
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


# Programs kept through the keeper of jaxcable.xla (jit_rollout(..., keep=NAME)): the public
# accel_limits and the tuner's derivative.


def _limits_args(n=64, seed=0):
    rng = np.random.default_rng(seed)
    r = np.stack([rng.uniform(0.2, 2.2, n), rng.uniform(0.2, 1.4, n), rng.uniform(0.1, 0.9, n)], 1)
    d = rng.normal(size=(n, 3))
    v = rng.normal(size=(n, 3)) * 0.5
    return r, d, v


def _limits_equal(a, b):
    for name in ("a_min", "a_max", "feasible"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), name


def test_kept_limits_programs_are_the_plain_call_bitwise(tmp_path):
    from jaxcable import xla

    robot = jc.paper_robot()
    r, d, v = _limits_args()
    ref = jc.accel_limits(robot, r, d, v, broken=2)
    assert 0 < int(np.sum(ref.feasible)) < len(r)  # feasible and infeasible (NaN) rows
    ref_iter = jc.accel_limits(robot, r, d, v, broken=2, method="iterative")
    first = ProgramStore(tmp_path)
    with xla.keeping_programs(first):
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=2), ref)
        assert (first.exported, first.loaded) == (1, 0)
        assert len(list(tmp_path.glob("*.bin"))) == 1
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=2), ref)  # kept in memory
        # Another cable is data (the same program); another method a static argument (another).
        jc.accel_limits(robot, r, d, v, broken=1)
        assert first.exported == 1
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=2, method="iterative"), ref_iter)
        assert first.exported == 2
        # Inside a transform the call is the plain one (a kept program has no derivative).
        grad = jax.grad(lambda x: jnp.sum(jc.accel_limits(robot, x, d, v, broken=2).a_max))
        kept_grad = grad(jnp.asarray(r))
        assert first.exported == 2
    assert xla._KEEPER is None  # restored on the way out
    assert np.array_equal(np.asarray(kept_grad), np.asarray(grad(jnp.asarray(r))), equal_nan=True)
    # Another process (a new store on the folder) loads them instead of tracing.
    second = ProgramStore(tmp_path)
    with xla.keeping_programs(second):
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=2), ref)
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=2, method="iterative"), ref_iter)
    assert (second.exported, second.loaded) == (0, 2)
    # Without a keeper nothing goes through a store.
    jc.accel_limits(robot, r, d, v, broken=2)
    assert (second.exported, second.loaded) == (0, 2)


@pytest.fixture
def fresh_xla_cache(tmp_path):
    """An empty compilation cache of its own for one test (every program compiled there is
    compiled, then answered by the cache), the session's restored after it."""
    from jax._src import compilation_cache

    before = jax.config.jax_compilation_cache_dir
    min_time = jax.config.jax_persistent_cache_min_compile_time_secs
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    yield
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", before)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_time)


def test_compiled_executables_are_kept_and_a_broken_one_is_replaced(tmp_path, fresh_xla_cache):
    from jax import export

    from jaxcable import xla

    robot = jc.paper_robot()
    r, d, v = _limits_args(n=48, seed=3)
    ref = jc.accel_limits(robot, r, d, v, broken=1)
    folder = tmp_path / "programs"
    first = ProgramStore(folder)
    with xla.keeping_programs(first):  # exported, compiled here: its executable is kept
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    assert (first.exported, first.loaded) == (1, 0)
    (exe,) = (folder / "exe").glob("*.pkl")
    (program,) = folder.glob("*.bin")
    assert exe.name.startswith(program.stem) and exe.stat().st_size > program.stat().st_size
    second = ProgramStore(folder)
    with xla.keeping_programs(second):  # the executable, not the exported program
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    assert (second.exported, second.loaded) == (0, 1)
    program.write_bytes(b"not a program")  # not read while the executable answers
    with xla.keeping_programs(ProgramStore(folder)):
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    # An executable that JAX's compilation cache answered is written from the cache's entry
    # (a program traced anew whose HLO the cache knows: an edit of the package that leaves the
    # program as it was), and it runs.
    exe.unlink()
    fourth = ProgramStore(folder)
    with xla.keeping_programs(fourth):  # the damaged program exported again, the cache answers
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    assert (fourth.exported, fourth.loaded) == (1, 0) and exe.exists()
    inode = exe.stat().st_ino  # (a file that failed when run is dropped and written anew)
    fifth = ProgramStore(folder)
    with xla.keeping_programs(fifth):  # that executable, not the exported program
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    assert (fifth.exported, fifth.loaded) == (0, 1) and exe.stat().st_ino == inode
    # Serialized again after its load instead (jaxlib 0.10: without its kernels), it loads,
    # fails at its first call (NOT_FOUND), and the program is compiled again instead.
    exe.unlink()
    exp = export.deserialize(bytearray(program.read_bytes()))
    compiled, _, fresh = programs.compile_exported(exp, jax.local_devices()[:1])
    assert isinstance(fresh, bytes) and len(fresh) > 1000  # the cache answered: its entry
    programs.keep_executable(exe, compiled)
    broken = exe.read_bytes()
    third = ProgramStore(folder)
    with xla.keeping_programs(third):
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)  # and after
    # Dropped (our own file), and written again from the cache's entry by the compilation that
    # answered instead: it runs.
    assert exe.exists() and exe.read_bytes() != broken
    inode = exe.stat().st_ino
    with xla.keeping_programs(ProgramStore(folder)):
        _limits_equal(jc.accel_limits(robot, r, d, v, broken=1), ref)
    assert exe.stat().st_ino == inode


class _Unregistered(NamedTuple):  # an output type the exported form cannot name
    x: jax.Array


def test_a_program_that_cannot_be_kept_runs_as_the_plain_call(tmp_path):
    from jaxcable import xla

    calls = []

    @partial(xla.jit_rollout, keep=("test.unregistered",), static_argnames=("scale",))
    def f(x, *, scale):
        calls.append(1)  # once per trace
        return _Unregistered(x * scale)

    store = ProgramStore(tmp_path)
    with xla.keeping_programs(store):
        out = f(jnp.arange(3.0), scale=2.0)
        assert np.array_equal(np.asarray(out.x), [0.0, 2.0, 4.0])
        assert f(jnp.arange(3.0), scale=2.0).x.shape == (3,)
    assert (store.exported, store.loaded) == (0, 0)
    assert not list(tmp_path.glob("*.bin"))
    # A static argument's value is part of the key; a positional string is not an array (no
    # key: the plain call).
    args = (jnp.arange(3.0),)
    assert store.key_of(f, args, {"scale": 2.0})[0] != store.key_of(f, args, {"scale": 3.0})[0]
    assert store.key_of(f, ("text",), {"scale": 2.0}) is None
    with pytest.raises(TypeError, match="static arguments by name"):
        xla.jit_rollout(lambda x: x, keep=("n",), static_argnums=0)


def test_the_tuners_kept_derivative_is_named_by_what_its_closure_captures(batch):
    from jaxcable.design import tune
    from jaxcable.design.objectives import DEFAULT_WEIGHTS

    robot, cases, settings = batch
    args = (robot, settings, cases)

    def key(*closure):
        return ProgramStore.key_of(tune._terms_jacobian(*closure), args, {})[0]

    base = key("cost", 1.0, DEFAULT_WEIGHTS)
    assert key("cost", 1.0, DEFAULT_WEIGHTS) == base
    assert key("clean", 1.0, DEFAULT_WEIGHTS) != base
    assert key("cost", 0.5, DEFAULT_WEIGHTS) != base
    heavier = dataclasses.replace(DEFAULT_WEIGHTS, tracking=DEFAULT_WEIGHTS.tracking * 2)
    assert key("cost", 1.0, heavier) != base


def test_the_command_line_keeps_programs_for_its_command_only(monkeypatch, capsys):
    from jaxcable import cli, xla

    seen = []
    real = ProgramStore.call

    def counted(self, program, args, kwargs):
        seen.append(program.keep)
        return real(self, program, args, kwargs)

    monkeypatch.setattr(ProgramStore, "call", counted)
    assert jax.config.jax_compilation_cache_dir  # (tests/conftest.py)
    assert cli.main(["limits", "--points", "3"]) == 0
    assert ("limits.accel_limits",) in seen
    assert xla._KEEPER is None
    assert "actuator (exact)" in capsys.readouterr().out


def test_a_session_keeps_the_store_installed_until_another_install(monkeypatch):
    """``keep_for_session`` (a notebook's first cell) installs the store of the compilation
    cache for the rest of the process: no block holds it, so it must outlive the call (a
    context manager entered and dropped would be closed by the garbage collector). A block
    of ``keeping_programs`` inside it restores it; without a cache it installs nothing."""
    import gc

    from jaxcable import xla

    monkeypatch.setattr(xla, "_KEEPER", None)  # (restored after the test)
    store = programs.keep_for_session()
    gc.collect()
    assert store is not None and store is programs.store_for_cache()
    assert xla.current_keeper() is store
    with xla.keeping_programs(None):
        assert xla.current_keeper() is None
    assert xla.current_keeper() is store
    assert xla.install_keeper(None) is store and xla.current_keeper() is None
    monkeypatch.setattr(programs, "store_for_cache", lambda: None)
    assert programs.keep_for_session() is None and xla.current_keeper() is None
