"""Failure studies: the states (seeded, inside the nominal workspace, flagged outside it), the
study file, the batch path against single `simulate` runs (every variant, every metric), the
paper case as a study state, the store (labels, resume after a kill, refusal of another study,
netCDF), the plots and the CLI."""

import dataclasses
import json
import subprocess
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest
import xarray as xr
import zarr

from jaxcable.errors import ConfigError, InputError, StoreError
from jaxcable.io import load_study, open_study
from jaxcable.recovery import simulate
from jaxcable.recovery.types import planning_settings
from jaxcable.runs import run_study
from jaxcable.runs.programs import store_for_cache
from jaxcable.studies import (
    Interval,
    Levels,
    StateSampling,
    compute,
    in_nominal_workspace,
    iter_study_chunks,
    quasi_random,
    study_layout,
)
from jaxcable.studies.engine import BATCH_STATES, METRICS, chunks_per_batch

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"
SMALL = SWEEPS / "failure_study_small.toml"
# Batch and single runs are the same code compiled for other batch sizes: equal to rounding
# (measured: <= 3e-12 relative on these states).
RTOL = 1e-9


@pytest.fixture(scope="module")
def small():
    # Through the session's program store, as a study runs its chunks (the store equals
    # simulate_batch bitwise: tests/test_programs.py), in the batches of a study run (its
    # three 16-state chunks per variant at once): one program with the store below.
    loaded = load_study(SMALL)
    store = store_for_cache()
    before = store.exported + store.loaded, len(store._calls)
    ds = compute(
        loaded.spec,
        loaded.chunk_states,
        simulate=store.simulate_batch,
        batch_states=BATCH_STATES,
    )
    # The planning variant is data: the study's three variants share one program (traced or
    # loaded at most once: one key).
    assert store.exported + store.loaded - before[0] <= 1
    assert len(store._calls) - before[1] <= 1, len(store._calls) - before[1]
    return loaded, ds


def test_quasi_random_states_are_seeded_and_low_discrepancy():
    a, b = quasi_random(4096, 8, seed=3), quasi_random(4096, 8, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, quasi_random(4096, 8, seed=4))
    assert a.min() >= 0 and a.max() < 1
    # Every 1-D projection fills [0, 1) evenly: each of 64 bins holds 64 +- a few points
    # (uniform random numbers would scatter by +-8).
    counts = np.stack([np.histogram(a[:, j], bins=64, range=(0, 1))[0] for j in range(8)])
    assert np.abs(counts - 64).max() <= 3
    # A continuation starts where the sequence left off.
    np.testing.assert_array_equal(quasi_random(10, 8, seed=3, start=100), a[100:110])


def test_states_lie_in_the_nominal_workspace(paper):
    sampling = StateSampling(
        x=Interval(-0.3, 2.7),
        y=Interval(-0.3, 1.9),
        z=Levels((0.2, 0.9)),
        speed=Interval(0.0, 1.0),
        direction="sphere",
        time=Levels((0.3,)),
        broken=(0, 2),
        count=300,
        seed=1,
    )
    sp = {0: np.array([1.85, 1.0, 0.3]), 2: np.array([0.55, 0.6, 0.3])}
    states = sampling.generate(paper, sp)
    assert states.n == 300 and states.in_workspace.all()
    assert np.asarray(in_nominal_workspace(paper, states.r_fail, states.v_fail)).all()
    speed = np.linalg.norm(states.v_fail, axis=1)
    assert speed.max() <= 1.0 + 1e-12 and speed.min() >= 0
    assert set(states.broken.tolist()) == {0, 2}
    np.testing.assert_array_equal(states.sp[states.broken == 2][0], sp[2])
    # The box reaches outside the frame and up to 0.9 m: the rejected candidates are the ones
    # the intact robot cannot hold (so a box region flags them instead).
    box = StateSampling(**{**sampling.__dict__, "region": "box"}).generate(paper, sp)
    assert not box.in_workspace.any() or box.in_workspace.all()  # box: not checked
    grid = _grid(paper)
    assert grid.n == 48 and 0 < grid.in_workspace.sum() < 48  # flagged, kept


def _grid(paper):
    """48 grid states of cable 3 (0-based 2), some outside the nominal workspace (flagged)."""
    return StateSampling(
        x=Interval(-0.2, 2.6, 8),
        y=Interval(-0.2, 1.8, 6),
        z=Levels((0.3,)),
        speed=Levels((0.5,)),
        direction=np.array([[1.0, 0, 0]]),
        time=Levels((0.3,)),
        broken=(2,),
        sampling="grid",
    ).generate(paper, {2: np.array([0.55, 0.6, 0.3])})


def test_small_chunks_roll_out_together_and_land_where_they_belong(paper):
    """Chunks rolled out several at a time (one batch per unit of work) give each chunk its
    own states' results, whichever chunks are left: a stand-in rollout whose every metric
    names its state and variant, on a grid of 48 states with some outside the workspace."""
    grid = _grid(paper)
    spec = dataclasses.replace(load_study(SMALL).spec, states=grid)
    plan = study_layout(spec, 16).plan  # 3 variants x 3 chunks of 16 states
    assert chunks_per_batch(plan) == 3 and chunks_per_batch(plan, 40) == 2
    calls = []

    def code(cases, settings):
        r = np.asarray(cases.r_fail)
        return r[:, 0] * 1e3 + r[:, 1] + 1e6 * int(np.asarray(settings.variant))

    def stand_in(robot, cases, settings, devices=None):
        calls.append(len(cases.broken))
        value = code(cases, settings)
        return types.SimpleNamespace(**{f: value for f in METRICS[:-1]})

    def run(chunks, per_batch):
        calls.clear()
        return {
            k: (region, out)
            for k, region, out in iter_study_chunks(
                spec, plan, chunks, simulate=stand_in, per_batch=per_batch
            )
        }

    one = run(None, 1)
    assert calls == [16] * 9
    three = run(None, 3)
    assert calls == [48] * 3  # one batch per variant
    some = run([0, 2, 4, 5, 7], 3)
    assert calls == [48, 48, 48]  # [0, 2], [4, 5], [7]: each batch padded to 3 chunks
    assert list(three) == list(one) and list(some) == [0, 2, 4, 5, 7]
    inside = grid.in_workspace
    assert 0 < inside.sum() < 48
    for k, (region, out) in one.items():
        for other in (three, some):
            if k in other:
                assert other[k][0] == region
                for name, value in out.items():
                    np.testing.assert_array_equal(other[k][1][name], value, err_msg=name)
        rows = np.arange(region[-1].start, region[-1].stop)
        variant = region[0].start
        want = grid.r_fail[rows, 0] * 1e3 + grid.r_fail[rows, 1] + 1e6 * variant
        got = out["recovery_time_s"][0]
        np.testing.assert_array_equal(got[inside[rows]], want[inside[rows]])
        assert np.isnan(got[~inside[rows]]).all()
        np.testing.assert_array_equal(out["simulated"][0], inside[rows])
    with pytest.raises(InputError, match="batch_states: expected a positive integer"):
        chunks_per_batch(plan, 0)


def test_study_file(small):
    loaded, ds = small
    spec = loaded.spec
    assert spec.dims == ("planning", "state") and spec.shape == (3, 48)
    assert sorted(set((spec.states.broken + 1).tolist())) == [1, 2, 3, 4]
    np.testing.assert_allclose(spec.sp[2], [0.55, 0.6, 0.3])
    # --set safe_pose.position works as for cases (one point for every broken cable).
    moved = load_study(SMALL, ["safe_pose.position=[0.7, 0.7, 0.3]", "states.broken=[3]"])
    np.testing.assert_allclose(moved.spec.states.sp, np.tile([0.7, 0.7, 0.3], (48, 1)))
    assert set(moved.spec.states.broken.tolist()) == {2}
    with pytest.raises(ConfigError, match=r"--set safe_pose.position=\[2.3, 1.5, 0.3\].*residual"):
        load_study(SMALL, ["safe_pose.position=[2.3, 1.5, 0.3]"])
    with pytest.raises(ConfigError, match=r"--set planning.variants=.*'previous'"):
        load_study(SMALL, ['planning.variants=["previous"]'])


@pytest.mark.parametrize("planning", ["actuator", "no_actuator", "iterative"])
def test_batch_results_equal_single_simulate_runs(small, planning):
    loaded, ds = small
    spec = loaded.spec
    part = ds.isel(planning=spec.planning.index(planning))
    # The variant as data, as in the study: the three variants share one compilation.
    settings = planning_settings(spec.settings, planning, among=spec.planning)
    cases = spec.states.cases()
    for i in range(24):  # 24 of the 48 states: all four broken cables
        case = jax.tree_util.tree_map(lambda x, i=i: x[i], cases)
        one = jax.device_get(simulate(spec.robot, case, settings)[1])
        for name, value in one._asdict().items():
            got = part[name].values[i]
            if np.asarray(value).dtype.kind == "f":
                np.testing.assert_allclose(
                    got, value, rtol=RTOL, atol=1e-12, equal_nan=True, err_msg=f"state {i} {name}"
                )
            else:
                assert got == value, (i, name, got, value)


def test_variants_differ_where_the_paper_says(small):
    _, ds = small
    act = ds.sel(planning="actuator")
    prev = ds.sel(planning="no_actuator")
    # Planning without actuator dynamics asks the motors for more than they give, more often.
    sat_act = float((act.torque_saturated_steps > 0).mean())
    sat_prev = float((prev.torque_saturated_steps > 0).mean())
    assert sat_prev > sat_act + 0.2
    assert float(act.clean.mean()) > float(prev.clean.mean())


def test_paper_case_as_a_study_state_equals_simulate():
    from jaxcable.report.figures import paper_case_as_study

    check = paper_case_as_study(SWEEPS)
    # In a batch of 16 (the three variants as data: the small study's compiled chunk) as
    # alone (batch = single): relative 1e-9 where the value is not rounding-level, 1e-12
    # absolute where it is (a shortfall of 1e-14 N).
    assert check["fields"] >= 70 and check["batch"] == 16
    assert check["max_rel_diff"] < 1e-9 and check["max_abs_diff_small"] < 1e-12


def test_study_store_labels_netcdf_and_refusal(small, tmp_path):
    loaded, mem = small
    path = tmp_path / "s.zarr"
    rep = run_study(loaded.spec, path, chunk_states=loaded.chunk_states, progress=False)
    assert rep.computed == rep.n_chunks == 9
    ds = open_study(path).load()
    assert ds.planning.values.tolist() == ["actuator", "no_actuator", "iterative"]
    for name in ("clean", "recovery_time_s", "scenario", "torque_saturated_steps"):
        np.testing.assert_array_equal(ds[name].values, mem[name].values, err_msg=name)
    assert ds.r_fail.dims == ("state", "axis") and ds.sp.dims == ("state", "axis")
    assert ds.broken.values.min() == 1 and ds.clean.dtype == bool
    assert ds.scenario.dtype == np.int32
    # Any xarray reads it without a warning (consolidated), and netCDF holds it.
    with __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("error")
        raw = xr.open_dataset(path, engine="zarr")
    assert "chunk_done" not in raw.variables
    raw.load().to_netcdf(tmp_path / "s.nc")
    back = xr.open_dataset(tmp_path / "s.nc")
    np.testing.assert_array_equal(back.clean.values, raw.clean.values)
    assert json.loads(back.attrs["robot"])["anchors"][2] == [2.4, 1.6, 1.0]
    # Another study is refused, this one resumed (nothing to do).
    other = load_study(SMALL, ["states.seed=8"]).spec
    with pytest.raises(StoreError, match="holds a different study"):
        run_study(other, path, progress=False)
    assert run_study(loaded.spec, path, progress=False).computed == 0


def test_study_plots(small):
    from jaxcable.io.store import decode_planning
    from jaxcable.report.plots import plot_dataset

    _, ds = small
    ds = decode_planning(ds)
    summary = plot_dataset(ds)
    assert len(summary.axes) == 3  # outcomes, recovery times, the verdict by phase
    # The per-phase breakdown covers every simulated state once: each variant's stack is 100 %.
    stacks = {}
    for bar in summary.axes[2].patches:
        x = round(bar.get_x() + bar.get_width() / 2, 6)
        stacks[x] = stacks.get(x, 0.0) + bar.get_height()
    assert len(stacks) == 3 and all(abs(v - 100.0) < 1e-9 for v in stacks.values()), stacks
    fig = plot_dataset(ds, "clean")
    assert len(fig.axes) == 3 * 4 + 1  # variants x cables, and the colour bar
    assert len(plot_dataset(ds, "recovery_time").axes) == 13


def test_survivability_by_broken_cable(small):
    """The clean share per broken cable: every simulated state in the row of its cable, the
    rows adding up to the study's totals, the shares and intervals in the table and the plot."""
    from jaxcable.io.store import decode_planning
    from jaxcable.report.comparison import (
        study_summary,
        survivability,
        survivability_markdown,
    )
    from jaxcable.report.plots import plot_dataset
    from jaxcable.stats import format_share

    _, ds = small
    ds = decode_planning(ds)
    surv = survivability(ds)
    total = study_summary(ds)
    sim = np.asarray(ds.simulated.isel(planning=0), bool)
    assert list(surv["variants"]) == ["actuator", "no_actuator", "iterative"]
    for name, rows in surv["variants"].items():
        assert list(rows) == [1, 2, 3, 4]
        assert sum(r["states"] for r in rows.values()) == total["states"] == sim.sum()
        assert sum(r["clean"] for r in rows.values()) == total["variants"][name]["clean"]
        assert sum(r["reached"] for r in rows.values()) == total["variants"][name]["reached"]
    # The variants differ on some cable (test_variants_differ_where_the_paper_says), so a
    # table that ignored the variant would fail here.
    cleans = {n: [r["clean"] for r in rows.values()] for n, rows in surv["variants"].items()}
    assert len({tuple(c) for c in cleans.values()}) > 1, cleans
    table = survivability_markdown(surv).splitlines()
    assert len(table) == 2 + 4
    row3 = surv["variants"]["actuator"][3]
    assert table[2 + 2].startswith(
        f"| 3 | {row3['states']} | {format_share(row3['clean'], row3['states'])} |"
    )
    fig = plot_dataset(ds, "survivability")
    bars = [b.get_height() for b in fig.axes[0].patches]
    want = [100 * r["clean"] / r["states"] for n in cleans for r in surv["variants"][n].values()]
    np.testing.assert_allclose(bars, want)


# A killed study resuming to an identical store: tests/test_runs.py (a --shard process killed
# with SIGKILL and rerun gives the plain run's store; a Dask worker killed mid-chunk) and
# tests/test_interrupts.py (a study interrupted by Ctrl-C). (A separate CLI kill-and-resume
# test here, 71 s, was removed for the suite's 20 minutes.)


# --------------------------------------------------------------------------- 2e8 states

#: A study of 2e8 states (its whole table: 2e8 x 11 float64, 17.6 GB) in at most this much
#: memory: JAX, one block of states (6 MB) and the resume record (measured: ~1 GiB).
HUGE_RSS_GIB = 3.0
HUGE = ["states.count=200000000", 'planning.variants=["actuator"]']

_HUGE_SCRIPT = r"""
import json, os, resource, sys, time
t0 = time.perf_counter()
def peak_gib():
    # This process's peak RSS: VmHWM (Linux), which starts afresh at exec. ru_maxrss does
    # not: Linux carries the forking process's peak over an exec, so a child of a pytest
    # worker that had compiled for minutes read 3.5 GiB (0.44 GiB alone).
    try:
        with open("/proc/self/status") as fh:
            kib = next(int(x.split()[1]) for x in fh if x.startswith("VmHWM:"))
        return kib / 2**20
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
import jax
jax.config.update("jax_enable_x64", True)
if os.environ.get("JAXCABLE_CACHE_DIR"):
    jax.config.update("jax_compilation_cache_dir", os.environ["JAXCABLE_CACHE_DIR"])
import numpy as np
from jaxcable.io.store import chunk_coords, prepare_store, write_chunk
from jaxcable.io.study_file import load_study
from jaxcable.studies.engine import study_layout
from jaxcable.studies.states import state_columns
out, overrides = sys.argv[1], json.loads(sys.argv[2])
loaded = load_study(os.path.join("sweeps", "failure_study_small.toml"), overrides)
layout = study_layout(loaded.spec, loaded.chunk_states)
opened = prepare_store(layout, out, what="study")
ready = time.perf_counter() - t0
# The first and the last chunk's states and coordinates (metrics: their fill values).
for k in (0, layout.plan.n_chunks - 1):
    region = layout.plan.region(k)
    shape = tuple(s.stop - s.start for s in region)
    values = {n: np.full(shape, v.fill, v.dtype) for n, v in layout.variables.items()}
    cols = state_columns(loaded.spec.states, region[-1].start, region[-1].stop)
    values.update({n: cols[n] for n in chunk_coords(layout, k)})
    write_chunk(out, opened.layout, k, region, values)
print(json.dumps({"ready_s": ready, "total_s": time.perf_counter() - t0,
    "rss_gib": peak_gib(),
    "chunks": layout.plan.n_chunks, "chunk": layout.plan.chunk[-1]}))
"""


def test_a_2e8_state_study_prepares_at_once_in_bounded_memory(tmp_path):
    """0.3 made every state up front (MemoryError: 23.8 GiB for the quasi-random table); now
    the store is ready in seconds and each chunk makes and writes its own states."""
    out = tmp_path / "huge.zarr"
    run = subprocess.run(
        [sys.executable, "-c", _HUGE_SCRIPT, str(out), json.dumps(HUGE)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["ready_s"] < 20 and got["rss_gib"] < HUGE_RSS_GIB, got
    # The file's 16 states per chunk grow to keep 100,000 chunks (each writes ~100 files).
    assert (got["chunks"], got["chunk"]) == (100_000, 2000)
    group = zarr.open_group(str(out), mode="r")
    spec = load_study(SMALL, ["states.count=4000"]).spec  # the same first rows
    np.testing.assert_array_equal(group["r_fail"][:2000], spec.states.rows(0, 2000).r_fail)
    np.testing.assert_array_equal(group["state"][-3:], [199_999_997, 199_999_998, 199_999_999])
    assert np.isnan(group["r_fail"][2000:4000]).all()  # not computed yet
