"""The run layer (issue 16): one driver for every chunked result, here, on a Dask cluster of
worker processes, and as the shards of a job array; faults kill real processes (SIGKILL).

A tiny study keeps it fast: 12 failure states of the small study, one planning variant, two
states per chunk (6 chunks), two chunks per rollout batch (3 units of work). This process and
the Dask workers share the session's persistent compilation cache; the command-line runs (one
JAX device per core) share one of their own, so each program compiles once for the whole test
module."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import xarray as xr

from jaxcable.errors import InputError, StoreError
from jaxcable.io.store import StoreInUse, chunks_done, open_study, store_lock
from jaxcable.io.study_file import load_study
from jaxcable.runs import CallbackProgress, parse_shard, run_study

ROOT = Path(__file__).resolve().parent.parent
SMALL = ROOT / "sweeps" / "failure_study_small.toml"
CHUNK = 2
# Two chunks per rollout batch (a unit of work: a Dask task, a shard's batch): three units, so
# that a worker or a shard can be killed between two of them.
BATCH = 2 * CHUNK
OVERRIDES = [
    "states.count=12",
    'planning.variants=["actuator"]',
    "simulation.duration=0.6",
    f"run.batch_states={BATCH}",
]
distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cache():
    """The session's compilation cache (tests/conftest.py), which the Dask workers take from
    this process. Not a folder of this module's own: JAX fixes its cache at the first
    compilation of the process, so a later change of ``jax_compilation_cache_dir`` would send
    the workers a folder that this process never writes (each worker then compiled the
    rollout itself, ~35 s each)."""
    folder = jax.config.jax_compilation_cache_dir
    assert folder and Path(folder).is_dir()
    return Path(folder)


@pytest.fixture(scope="module")
def spec():
    return load_study(SMALL, OVERRIDES).spec


@pytest.fixture(scope="module")
def reference(spec, cache, tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    rep = run_study(spec, path, chunk_states=CHUNK, batch_states=BATCH, progress=False)
    assert rep.computed == rep.n_chunks == 6
    return path


def _cli(out, *extra, cache=None):
    env = {**os.environ, "JAXCABLE_CACHE_DIR": str(cache)} if cache else None
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jaxcable.cli",
            "study",
            str(SMALL),
            "--out",
            str(out),
            *[a for o in OVERRIDES for a in ("--set", o)],
            "--chunk-states",
            str(CHUNK),
            "--no-progress",
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _finish(proc, timeout=600) -> tuple[int, str]:
    """Wait for ``proc``; its exit code and stderr (the pipe closed)."""
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


@pytest.fixture(scope="module")
def cli_cache(tmp_path_factory):
    """The command-line runs' own compilation cache: they start one JAX device per core (this
    process has one), and their Dask workers load the plain run's programs from it."""
    return tmp_path_factory.mktemp("cli-xla-cache")


@pytest.fixture(scope="module")
def cli_reference(cli_cache, tmp_path_factory):
    """The plain run through the command line (which starts one JAX device per core: the
    runs it is compared with start the same way)."""
    path = tmp_path_factory.mktemp("cli") / "plain.zarr"
    proc = _cli(path, cache=cli_cache)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return path


def _done_or_none(path):
    """The resume record, or None while the store is still being created."""
    try:
        return chunks_done(path)
    except Exception:  # noqa: BLE001 - not there yet
        return None


def _assert_same_store(a: Path, b: Path, rtol: float = 0.0, atol: float = 0.0, attrs_but=()):
    """Equal stores: bitwise (``rtol=0``), or floats to ``rtol`` and everything else exactly;
    the same attributes but ``attrs_but``."""
    da, db = open_study(a).load(), open_study(b).load()
    assert set(da.data_vars) == set(db.data_vars)
    for name in da.data_vars:
        x, y = da[name].values, db[name].values
        if (rtol or atol) and x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)
    for name in da.coords:
        np.testing.assert_array_equal(da[name].values, db[name].values, err_msg=name)
    drop = set(attrs_but)
    assert {k: v for k, v in da.attrs.items() if k not in drop} == {
        k: v for k, v in db.attrs.items() if k not in drop
    }


def test_another_batch_size_gives_the_same_store_to_rounding(spec, reference, tmp_path):
    """One chunk per rollout batch (6 batches of 2 states) against the reference's two (3 of
    4): the same store to rounding, not bitwise (XLA compiles each batch shape on its own;
    seen: 1 ulp in a position error, 1e-14 N against 1.2e-14 N in rounding-level
    shortfalls). Every process of a run takes the run's batch
    size, so its stores are bitwise equal (the tests above)."""
    out = tmp_path / "one.zarr"
    rep = run_study(spec, out, chunk_states=CHUNK, batch_states=CHUNK, progress=False)
    assert rep.computed == 6
    # As tests/test_studies.py compares batch and single runs: relative 1e-9, and 1e-12
    # absolute for rounding-level values (1e-14 N tension shortfalls).
    _assert_same_store(reference, out, rtol=1e-9, atol=1e-12, attrs_but=["batch_states"])
    assert open_study(out).attrs["batch_states"] == CHUNK  # recorded


def test_variables_read_with_zarr_alone_are_the_datasets(reference):
    """`read_variables` (Zarr alone, the command line's survivability table after a study)
    gives every variable of the store as xarray's dataset holds it: dimensions, dtype and
    values; the table from it equals `survivability` of the dataset, and neither imports
    xarray nor pandas (a fresh process)."""
    from jaxcable.io.store import read_variables
    from jaxcable.report.comparison import survivability, survivability_of_store
    from jaxcable.studies.engine import FORMAT

    ds = open_study(reference, names=False).load()
    names = [*ds.data_vars, *ds.coords]
    got, attrs = read_variables(reference, FORMAT, "study", names, optional=("broken2",))
    assert set(got) == set(names) and "broken2" not in got  # one failure per state here
    for name in names:
        dims, values = got[name]
        assert dims == ds[name].dims, name
        assert values.dtype == ds[name].dtype, (name, values.dtype, ds[name].dtype)
        np.testing.assert_array_equal(values, ds[name].values, err_msg=name)
    assert attrs == ds.attrs
    want = survivability(open_study(reference))
    assert survivability_of_store(reference) == want and list(want["variants"]) == ["actuator"]
    with pytest.raises(StoreError, match="no variable 'nope'"):
        read_variables(reference, FORMAT, "study", ["nope"])
    # Its 2-state chunks (at most 16 bytes) are stored raw: compressing a chunk that fits one
    # 4 KiB block of the file system saves no disk (store.RAW_CHUNK_BYTES); bigger ones zstd.
    import zarr

    from jaxcable.io.store import RAW_CHUNK_BYTES, _compressors

    group = zarr.open_group(str(reference), mode="r")
    assert all(group[name].compressors == () for name in ds.data_vars)
    assert _compressors((RAW_CHUNK_BYTES // 8,), np.float64) is None
    assert _compressors((RAW_CHUNK_BYTES // 8 + 1,), np.float64) == "auto"
    code = (
        "import sys; from jaxcable.report.comparison import survivability_of_store as s; "
        f"s({str(reference)!r}); print([m for m in ('xarray', 'pandas') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr[-2000:]


def test_a_resume_rolls_out_as_the_run_that_made_the_store(spec, reference, tmp_path):
    """A store records its batch size, and a resume asking for another takes the store's:
    half the store made in batches of 4 states (one shard), the rest resumed asking for 2
    gives the reference bitwise (in batches of 2, a position error differs by 1 ulp: the
    test above)."""
    path = tmp_path / "r.zarr"
    run_study(spec, path, chunk_states=CHUNK, batch_states=BATCH, progress=False, shard=(0, 2))
    assert chunks_done(path).tolist() == [True, False] * 3
    rep = run_study(spec, path, chunk_states=CHUNK, batch_states=CHUNK, progress=False)
    assert rep.computed == 3
    _assert_same_store(reference, path)


def test_progress_is_one_protocol(spec, reference, tmp_path):
    seen = []
    run_study(
        spec,
        tmp_path / "p.zarr",
        chunk_states=CHUNK,
        batch_states=BATCH,
        progress=CallbackProgress(lambda done, total: seen.append((done, total))),
    )
    assert seen[0] == (0, 12) and seen[-1] == (12, 12) and len(seen) == 7
    seen.clear()
    run_study(
        spec,
        tmp_path / "p.zarr",
        chunk_states=CHUNK,
        batch_states=BATCH,
        progress=lambda d, t: seen.append(d),
    )
    assert seen == [12]  # resumed: nothing left
    _assert_same_store(reference, tmp_path / "p.zarr")


def test_a_second_run_on_a_store_in_use_is_refused(spec, reference, tmp_path):
    path = tmp_path / "busy.zarr"
    with store_lock(path, "run"):  # another run holds the store
        with pytest.raises(StoreInUse, match="in use by another run"):
            run_study(spec, path, chunk_states=CHUNK, batch_states=BATCH, progress=False)
    # Through the CLI: one line, exit code 2, nothing computed.
    with store_lock(path, "run"):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "jaxcable.cli",
                "study",
                str(SMALL),
                "--out",
                str(path),
                *[a for o in OVERRIDES for a in ("--set", o)],
                "--chunk-states",
                str(CHUNK),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert proc.returncode == 2, proc.stderr
    lines = [x for x in proc.stderr.splitlines() if x.startswith("jaxcable: error")]
    assert len(lines) == 1 and "in use by another run" in lines[0], proc.stderr
    # A lock released (the other run ended or died) leaves nothing stale behind.
    run_study(spec, path, chunk_states=CHUNK, batch_states=BATCH, progress=False)
    _assert_same_store(reference, path)


def test_a_worker_takes_the_clients_cache_only_without_one_of_its_own(tmp_path):
    from jaxcable.runs._worker import apply

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    mine = {n: getattr(jax.config, n) for n in names}
    assert mine["jax_compilation_cache_dir"]  # this session's (tests/conftest.py)
    client = {"jax_enable_x64": True, names[0]: str(tmp_path / "client"), names[1]: 7.0}
    try:
        apply(client)  # a worker with a cache folder of its own keeps it
        assert {n: getattr(jax.config, n) for n in names} == mine
        jax.config.update(names[0], None)
        (tmp_path / "a-file").write_text("")
        apply({**client, names[0]: str(tmp_path / "a-file" / "xla")})  # cannot be made
        assert jax.config.jax_compilation_cache_dir is None
        assert jax.config.jax_persistent_cache_min_compile_time_secs == mine[names[1]]
        apply(client)  # none of its own: the client's
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "client")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 7.0
        assert (tmp_path / "client").is_dir()
    finally:
        for n, value in mine.items():
            jax.config.update(n, value)


def test_a_store_that_another_run_is_creating_is_waited_for(spec, tmp_path):
    """A shard that starts while another creates the store (its lock files there, the store
    half made under the init lock) waits for it and joins, instead of refusing a folder that
    is "not a jaxcable store" (seen once in three runs of the two-shard test below). The
    CLI's early check (``check_output``, before any work) waits the same way: it refused the
    folder in a later run of that test."""
    from jaxcable.io.store import check_output, prepare_store
    from jaxcable.studies.engine import study_layout

    path = tmp_path / "s.zarr"
    layout = study_layout(spec, CHUNK)
    half_made = threading.Event()

    def creator():
        with store_lock(path, "run", shared=True), store_lock(path, "init", wait=True):
            (path / "zarr.json").write_text("{}")  # zarr's metadata first, our attributes later
            half_made.set()
            time.sleep(1.0)
            (path / "zarr.json").unlink()
            prepare_store(layout, path, what="study")

    thread = threading.Thread(target=creator)
    thread.start()
    assert half_made.wait(30)
    assert check_output(path, expect=layout.format) == "resume"  # the CLI's check: waited
    rep = run_study(
        spec, path, chunk_states=CHUNK, batch_states=BATCH, progress=False, shard=(1, 2)
    )
    thread.join()
    assert rep.computed == 3 and chunks_done(path)[1::2].all() and not chunks_done(path).all()
    # A folder of someone else's with such content is still refused at once.
    other = tmp_path / "other"
    other.mkdir()
    (other / "zarr.json").write_text("{}")
    with pytest.raises(StoreError, match="not a jaxcable store"):
        run_study(spec, other, chunk_states=CHUNK, batch_states=BATCH, progress=False, shard=(1, 2))
    with pytest.raises(StoreError, match="not a jaxcable store"):
        check_output(other, expect=layout.format)
    assert sorted(e.name for e in other.iterdir()) == ["zarr.json"]


def test_shard_argument():
    assert parse_shard("0/4") == (0, 4) and parse_shard("3/4") == (3, 4)
    for bad in ("4/4", "-1/2", "1", "a/b", "1/0"):
        with pytest.raises(InputError, match="shard: expected K/N"):
            parse_shard(bad)


@pytest.mark.slow
def test_dask_local_cluster_equals_the_plain_run_and_survives_a_killed_worker(
    spec, reference, cache, tmp_path
):
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        rep = run_study(
            spec,
            tmp_path / "d.zarr",
            chunk_states=CHUNK,
            batch_states=BATCH,
            progress=False,
            client=client,
        )
        assert rep.computed == 6
        _assert_same_store(reference, tmp_path / "d.zarr")

        # A worker killed (SIGKILL) while it computes a chunk: the chunk runs again elsewhere.
        pids = client.run(os.getpid)
        out = tmp_path / "k.zarr"
        result = {}
        runner = threading.Thread(
            target=lambda: result.update(
                rep=run_study(
                    spec, out, chunk_states=CHUNK, batch_states=BATCH, progress=False, client=client
                )
            )
        )
        runner.start()
        killed = None
        deadline = time.monotonic() + 120
        while killed is None and time.monotonic() < deadline:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy and _done_or_none(out) is not None and _done_or_none(out).sum() >= 1:
                killed = pids[busy[0]]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        runner.join(timeout=300)
        assert killed is not None, "no chunk was running to be killed"
        assert not runner.is_alive() and result["rep"].computed == 6
        _assert_same_store(reference, out)


@pytest.mark.slow
def test_workers_flag_through_the_cli(cli_reference, cli_cache, tmp_path):
    """`jaxcable study ... --workers 2` and the plain run give equal stores, bitwise: the
    workers load the programs that the plain run compiled from the client's compilation cache
    (compiled by the workers themselves, processes that a Dask nanny starts in another
    environment, one metric of one rollout differed by 5e-12 relative)."""
    out = tmp_path / "w.zarr"
    proc = _cli(out, "--workers", "2", cache=cli_cache)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    _assert_same_store(cli_reference, out)


def _shard(out, k, n, cache):
    return _cli(out, "--shard", f"{k}/{n}", cache=cache)


@pytest.mark.slow
def test_two_shards_one_killed_and_rerun_give_the_same_store(cli_reference, cli_cache, tmp_path):
    cache = cli_cache
    out = tmp_path / "s.zarr"
    first, second = _shard(out, 0, 2, cache), _shard(out, 1, 2, cache)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # kill shard 1 once it has written a chunk
            if _done_or_none(out) is not None and _done_or_none(out)[1::2].sum() >= 1:
                break
            if second.poll() is not None:  # it ended by itself: say why below
                break
            time.sleep(0.05)
        second.send_signal(signal.SIGKILL)
        rc, err = _finish(second, 60)
        assert rc == -signal.SIGKILL, err
        rc, err = _finish(first, 300)
        assert rc == 0, err
    finally:  # a failure above leaves no process behind (its warning would fail a later test)
        for proc in (first, second):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    done = chunks_done(out)
    assert done[0::2].all() and not done.all()  # shard 0 finished; shard 1 did not
    rc, err = _finish(_shard(out, 1, 2, cache), 300)
    assert rc == 0, err
    assert chunks_done(out).all()
    _assert_same_store(cli_reference, out)  # the same kind of process: bitwise
    raw = xr.open_zarr(out)  # consolidated by whichever shard finished last
    assert list(raw.planning.values) == ["actuator"]


# --------------------------------------------------------------------------- states per chunk

#: 48 grid states outside the frame (x < 0): nothing is rolled out, so the store machinery
#: runs in a fraction of a second.
OUTSIDE = [
    'states.sampling="grid"',
    "states.x=[-0.5, -0.4, -0.3]",
    "states.y=[0.5, 0.6]",
    'states.direction="towards_sp"',
    "states.speed=[0.5]",
    'planning.variants=["actuator", "no_actuator"]',
]


def test_coordinates_are_written_by_their_chunks_and_resume(tmp_path):
    import dataclasses

    import zarr

    from jaxcable.io.store import chunk_coords, chunks_done, prepare_store, write_chunk
    from jaxcable.runs.results import StudyChunks
    from jaxcable.studies.engine import compute, study_layout
    from jaxcable.studies.states import STATE_COORDS, SampledStates

    spec = load_study(SMALL, OUTSIDE).spec
    assert isinstance(spec.states, SampledStates) and spec.shape == (2, 48)
    layout = study_layout(spec, 16)  # 2 x 3 chunks; the first variant's write the states
    assert chunk_coords(layout, 1) == tuple(STATE_COORDS) and chunk_coords(layout, 4) == ()
    path = tmp_path / "s.zarr"
    opened = prepare_store(layout, path, what="study")
    assert opened.todo == tuple(range(6))
    group = zarr.open_group(str(path), mode="r")
    assert list(group["_jaxcable"].attrs["coords_per_chunk"]) == list(STATE_COORDS)
    assert not (path / "r_fail" / "c").exists()  # nothing made at prepare
    for k, region, values in StudyChunks(spec).iter_chunks(opened.layout, [0, 1, 4]):
        if k == 0:  # one variable's write fails: raised, and the chunk is not recorded done
            bad = dict(values, clean=np.asarray(values["clean"])[..., :3])  # (no broadcast)
            with pytest.raises(ValueError):
                write_chunk(path, opened.layout, k, region, bad)
            continue
        write_chunk(path, opened.layout, k, region, values)
    assert chunks_done(path).tolist() == [False, True, False, False, True, False]
    r = np.asarray(zarr.open_group(str(path), mode="r")["r_fail"][...])
    np.testing.assert_array_equal(r[16:32], spec.states.rows(16, 32).r_fail)  # bitwise
    assert np.isnan(r[32:]).all()  # (chunk 0's other variables may be on disk, not done)
    # A done chunk whose coordinates are missing is computed again; then the store holds the
    # in-memory result (values and coordinates; the store encodes list attributes as JSON).
    (path / "t_fail" / "c" / "1").unlink()
    rep = run_study(spec, path, chunk_states=16, progress=False)
    assert (rep.computed, rep.skipped, rep.repaired) == (5, 1, 1)
    xr.testing.assert_equal(open_study(path).load(), compute(spec, 16))
    # A store that holds its coordinates whole (0.3) resumes: they are not written again.
    table = dataclasses.replace(spec, states=spec.states.table())
    assert table.fingerprint() == spec.fingerprint()
    old = tmp_path / "old.zarr"
    prepare_store(study_layout(table, 16), old, what="study")
    run_study(spec, old, chunk_states=16, progress=False)
    xr.testing.assert_identical(open_study(old).load(), open_study(path).load())


def test_a_failed_concurrent_store_write_is_raised_after_every_write_ended():
    # The store's arrays are created, and each chunk written, with zarr's writes in flight at
    # once (jaxcable.io.store._all): a failure is raised only once none is left running.
    import asyncio

    from jaxcable.io.store import _all

    ended = []

    async def slow(value):
        await asyncio.sleep(0.05)
        ended.append(value)
        return value

    async def fails():
        raise OSError("No space left on device")

    assert asyncio.run(_all([slow(1), slow(2)])) == [1, 2]
    ended.clear()
    with pytest.raises(OSError, match="No space left"):
        asyncio.run(_all([slow(3), fails(), slow(4)]))
    assert sorted(ended) == [3, 4]
