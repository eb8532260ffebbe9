"""Sweeps: results equal :func:`jaxcable.accel_limits` point for point for every geometry
and swept parameter; chunks tile the grid; stores carry labels and attributes; a store of
another sweep is refused; an interrupted sweep (a killed subprocess) resumes to an identical
store; two devices give the one-device results; one compilation per variant."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

import jaxcable as jc
from jaxcable import maps as sw
from jaxcable.chunks import decode_attr
from jaxcable.cli import main
from jaxcable.errors import StoreError
from jaxcable.io import load_sweep, sweep_from_dict
from jaxcable.io.store import open_sweep
from jaxcable.runs import run_sweep

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"
SP = np.array([0.55, 0.6, 0.3])
# Same kernel, same inputs, but a separate compilation (vmap over a different batch shape):
# XLA may fuse differently, so agreement is to rounding, not bitwise.
RTOL = 1e-12


def _small_fig5(nx=25, ny=17, *extra):
    return load_sweep(SWEEPS / "fig5_fig6.toml", [f"grid.x.num={nx}", f"grid.y.num={ny}", *extra])


def _check(ds, robot, r, d, v, broken, act, sel):
    lim = jc.accel_limits(robot, r, d, v, broken=broken, actuator=act)
    part = ds.sel(actuator=act, **sel)
    np.testing.assert_array_equal(part.feasible.values, np.asarray(lim.feasible))
    for name in ("a_min", "a_max"):
        np.testing.assert_allclose(
            part[name].values, getattr(lim, name), rtol=RTOL, atol=1e-12, equal_nan=True
        )
    return lim


def test_grid_towards_matches_accel_limits(paper):
    spec = _small_fig5(49, 17).spec  # 0.05 m x 0.1 m: the SP is a grid point
    ds = sw.compute(spec, chunk_items=100)  # 5 rows per chunk: many chunks, a partial last one
    assert ds.a_max.dims == ("actuator", "x", "y", "z")
    X, Y = np.meshgrid(ds.x.values, ds.y.values, indexing="ij")
    r = np.stack([X, Y, np.full_like(X, 0.3)], -1)
    d = SP - r
    d[np.linalg.norm(d, axis=-1) < sw.AT_TARGET] = 0.0  # the documented rule at the target
    for act in (False, True):
        lim = _check(ds.squeeze("z"), paper, r, d, None, 2, act, {})
        assert np.mean(np.asarray(lim.feasible)) > 0.9
    # The SP itself is on the grid: no direction there, so infeasible (a value, not an error).
    at_sp = ds.sel(x=0.55, y=0.6, method="nearest").squeeze()
    assert np.isclose(float(at_sp.x), 0.55) and not at_sp.feasible.any()


def test_lines_match_accel_limits(paper):
    spec = load_sweep(SWEEPS / "fig7.toml", ["lines.distance.step=0.5"]).spec
    ds = sw.compute(spec)
    e = np.stack([ds.dir_x.values, ds.dir_y.values, ds.dir_z.values], -1)
    s = ds.distance.values
    r = SP + s[None, :, None] * e[:, None, :]
    d = np.broadcast_to(-e[:, None, :], r.shape)
    for act in (False, True):
        _check(ds, paper, r, d, None, 2, act, {})
    # The nine lines of Fig. 7: azimuth 0-45 deg, elevation 0-10 deg.
    assert ds.sizes["direction"] == 9 and float(ds.elevation_deg.max()) == 10.0
    np.testing.assert_allclose(
        e[-1], [np.cos(np.radians(10)) * np.sqrt(0.5)] * 2 + [np.sin(np.radians(10))]
    )


def test_sphere_directions_with_speed_match(paper):
    data = {
        "robot": {"broken": 0},
        "grid": {"x": [0.4, 1.2], "y": [0.3, 0.9, 1.3], "z": [0.0, 0.5]},
        "direction": {"sphere": 5},
        "motion": {"speed": 0.7},
    }
    spec = sweep_from_dict(data, "t.toml").spec
    ds = sw.compute(spec, chunk_items=7)
    assert ds.a_max.dims == ("actuator", "x", "y", "z", "direction")
    dirs = sw.fibonacci_sphere(5)
    X, Y, Z = np.meshgrid(ds.x.values, ds.y.values, ds.z.values, indexing="ij")
    r = np.broadcast_to(np.stack([X, Y, Z], -1)[..., None, :], X.shape + (5, 3))
    d = np.broadcast_to(dirs, r.shape)
    for act in (False, True):
        _check(ds, paper, r, d, 0.7 * d, None, act, {})
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)


def test_parameter_and_speed_dimensions_match(paper):
    spec = _small_fig5(7, 5, "params.rho=[0.03, 0.045]").spec
    spec = dataclasses.replace(spec, params=spec.params + (sw.Axis("speed", [0.0, 0.64], "m/s"),))
    ds = sw.compute(spec, chunk_items=10)
    assert ds.a_max.dims[:3] == ("rho", "speed", "actuator")
    X, Y = np.meshgrid(ds.x.values, ds.y.values, indexing="ij")
    r = np.stack([X, Y, np.full_like(X, 0.3)], -1)
    d = SP - r
    unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    for rho in (0.03, 0.045):
        for speed in (0.0, 0.64):
            for act in (False, True):
                _check(
                    ds.squeeze("z"),
                    paper.replace(rho=rho),
                    r,
                    d,
                    speed * unit,
                    2,
                    act,
                    {"rho": rho, "speed": speed},
                )
    # The parameter matters where it should: with actuator dynamics at speed.
    moving = ds.sel(speed=0.64, actuator=True).a_max
    assert float(abs(moving.sel(rho=0.03) - moving.sel(rho=0.045)).max()) > 0.1


@pytest.mark.parametrize("chunk_items", [1, 17, 64, 1000, 10**9])
def test_plan_tiles_the_grid_once(chunk_items):
    spec = _small_fig5(9, 8, "params.rho=[0.03, 0.04, 0.05]").spec
    layout = sw.plan(spec, chunk_items)
    count = np.zeros(layout.shape, int)
    for k in range(layout.n_chunks):
        region = layout.region(k)
        count[region] += 1
        assert layout.items(k) <= max(chunk_items, 8)  # a whole innermost row at least
    assert (count == 1).all()


def test_compiles_once_per_variant(paper):
    spec = _small_fig5(31, 9, "params.c_min=[-2.0, -1.4, -1.1]").spec
    from jaxcable.maps import engine

    engine._chunk_kernel.clear_cache()
    sw.compute(spec, chunk_items=50)  # 3 values x 2 variants x 6 chunks (one partial)
    assert engine._chunk_kernel._cache_size() == 2


def test_store_is_labelled_and_matches_compute(tmp_path):
    spec = _small_fig5(13, 9).spec
    rep = run_sweep(spec, tmp_path / "m.zarr", chunk_items=40, progress=False)
    assert rep.computed == rep.n_chunks == 8 and rep.skipped == 0
    ds = open_sweep(tmp_path / "m.zarr")
    mem = sw.compute(spec, chunk_items=40)
    xr.testing.assert_identical(ds.load(), mem)
    assert ds.a_max.attrs["units"] == "m/s^2" and ds.x.attrs["units"] == "m"
    assert ds.actuator.values.tolist() == [False, True] and ds.a_max.dtype == np.float64
    assert ds.attrs["sweep_text"] == spec.text and ds.attrs["jaxcable_version"] == jc.__version__
    assert decode_attr(ds.attrs, "robot")["anchors"][2] == [2.4, 1.6, 1.0]
    assert ds.attrs["broken_cable"] == 3
    # xarray alone reads it (no jaxcable needed to use the data).
    raw = xr.open_dataset(tmp_path / "m.zarr", engine="zarr", consolidated=False)
    # The resume record is bookkeeping, hidden from the dataset view.
    assert set(raw.data_vars) == {"a_min", "a_max", "feasible"} and "chunk" not in raw.dims
    # Consolidated metadata: the default open gives no warning; netCDF holds the attributes.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plain = xr.open_dataset(tmp_path / "m.zarr", engine="zarr").load()
    plain.to_netcdf(tmp_path / "m.nc")
    back = xr.open_dataset(tmp_path / "m.nc").load()
    np.testing.assert_array_equal(back.a_max.values, plain.a_max.values)
    assert back.attrs["sweep_text"] == spec.text


def test_store_refuses_another_sweep_and_non_stores(tmp_path, monkeypatch):
    spec = _small_fig5(5, 4).spec
    other = _small_fig5(5, 4, "robot.rho=0.03").spec
    path = tmp_path / "m.zarr"
    run_sweep(spec, path, progress=False)
    with pytest.raises(StoreError, match="holds a different sweep.*overwrite=True") as info:
        run_sweep(other, path, progress=False)
    assert "--overwrite" in info.value.cli_message()
    assert "jax_enable_x64" not in str(info.value)
    # A script with float64 off (its states and SPs in float32) is told so.
    import jaxcable.io.store as store

    monkeypatch.setattr(store, "_x64_enabled", lambda: False)
    with pytest.raises(StoreError, match=r"enable float64 first \(jax_enable_x64: it is off"):
        run_sweep(other, path, progress=False)
    monkeypatch.undo()
    assert run_sweep(spec, path, progress=False).computed == 0  # same sweep: nothing to do
    rep = run_sweep(other, path, progress=False, overwrite=True)
    assert rep.computed == rep.n_chunks
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("keep me")
    with pytest.raises(StoreError, match="not a readable Zarr store|not a jaxcable"):
        run_sweep(spec, tmp_path / "notes", progress=False)
    assert (tmp_path / "notes" / "a.txt").read_text() == "keep me"
    with pytest.raises(StoreError, match="not a jaxcable store"):
        open_sweep(tmp_path / "notes")


class _Cli:
    """``python -m jaxcable.cli ARGS`` in a subprocess, its output in files (no pipes to
    fill up while the test polls the store)."""

    def __init__(self, tmp_path, *args):
        self.out = tmp_path / f"out{id(self)}.txt"
        self.err = tmp_path / f"err{id(self)}.txt"
        with open(self.out, "w") as out, open(self.err, "w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "jaxcable.cli", *args], cwd=ROOT, stdout=out, stderr=err
            )

    def wait(self, timeout=300):
        rc = self.proc.wait(timeout=timeout)
        return rc, self.out.read_text(), self.err.read_text()


def _done(path):
    try:
        record = path / "_jaxcable" / "chunk_done"
        return int(np.asarray(zarr.open_array(str(record), mode="r")[...]).sum())
    except Exception:  # noqa: BLE001 - not created yet
        return 0


@pytest.mark.slow
def test_killed_sweep_resumes_to_an_identical_store(tmp_path):
    args = [
        "sweep",
        "sweeps/fig5_fig6.toml",
        "--set",
        "grid.x.num=241",  # 482 chunks of 161 points
        "--set",
        "grid.y.num=161",
        "--chunk-items",
        "161",
        "--no-progress",
    ]
    rc, _, err = _Cli(tmp_path, *args, "--out", str(tmp_path / "ref.zarr")).wait()
    assert rc == 0, err
    path = tmp_path / "m.zarr"
    cli = _Cli(tmp_path, *args, "--out", str(path))
    deadline = time.time() + 240
    while _done(path) < 20 and cli.proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    cli.proc.send_signal(signal.SIGKILL)  # a hard interruption: no clean-up runs
    cli.wait()
    done = _done(path)
    total = 2 * 241
    assert 20 <= done < total, f"the sweep was not interrupted mid-way ({done} chunks done)"
    with pytest.raises(StoreError, match="incomplete sweep"):
        open_sweep(path)
    rc, out, err = _Cli(tmp_path, *args, "--out", str(path)).wait()
    assert rc == 0, err
    assert f"computed {total - done} chunk(s), {done} already present (resumed)" in out
    a, b = (
        zarr.open_group(str(path), mode="r"),
        zarr.open_group(str(tmp_path / "ref.zarr"), mode="r"),
    )
    assert dict(a.attrs) == dict(b.attrs)
    assert sorted(a.array_keys()) == sorted(b.array_keys())
    for name in a.array_keys():
        np.testing.assert_array_equal(a[name][...], b[name][...], err_msg=name)


def test_cli_sweep_and_plot(tmp_path, capsys):
    store, png = tmp_path / "m.zarr", tmp_path / "f.png"
    assert (
        main(
            [
                "sweep",
                "sweeps/fig5_fig6.toml",
                "--set",
                "grid.x.num=25",
                "--set",
                "grid.y.num=17",
                "--out",
                str(store),
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["plot", str(store), "--out", str(png), "--var", "both"]) == 0
    assert png.stat().st_size > 10_000
    assert main(["sweep", "sweeps/fig7.toml", "--out", str(store), "--no-progress"]) == 2
    assert "holds a different sweep" in capsys.readouterr().err
    assert main(["sweep", "sweeps/nope.toml", "--out", str(store)]) == 2
    assert "cannot read" in capsys.readouterr().err


SHARD_SCRIPT = """
import os, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jaxcable import maps as sw
from jaxcable.io import load_sweep
assert len(jax.devices()) == int(sys.argv[2]), jax.devices()
out = {}
for name, sets in [("fig5_fig6", ["grid.x.num=41", "grid.y.num=27"]),
                   ("fig7", ["lines.distance.step=0.25"])]:
    spec = load_sweep(f"sweeps/{name}.toml", sets).spec
    ds = sw.compute(spec, chunk_items=333)
    for v in ("a_min", "a_max", "feasible"):
        out[f"{name}_{v}"] = ds[v].values
np.savez(sys.argv[1], **out)
"""


@pytest.mark.parametrize("devices", [2])
def test_two_devices_equal_one(tmp_path, devices):
    results = []
    for n in (1, devices):
        env = dict(
            os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu"
        )
        out = tmp_path / f"r{n}.npz"
        res = subprocess.run(
            [sys.executable, "-c", SHARD_SCRIPT, str(out), str(n)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, res.stderr
        results.append(np.load(out))
    one, two = results
    for key in one.files:
        if key.endswith("feasible"):
            np.testing.assert_array_equal(one[key], two[key])
        else:  # to rounding: the sharded programme is compiled separately
            np.testing.assert_allclose(one[key], two[key], rtol=RTOL, atol=1e-12, equal_nan=True)


def test_float32_sweep(tmp_path):
    script = """
import jax, numpy as np
from jaxcable import maps as sw
from jaxcable.io import load_sweep
spec = load_sweep("sweeps/fig5_fig6.toml", ["grid.x.num=25", "grid.y.num=17"]).spec
ds = sw.compute(spec)
assert ds.a_max.dtype == np.float32, ds.a_max.dtype
print(float(ds.a_max.max()), float(ds.feasible.mean()))
"""
    env = dict(os.environ, JAX_ENABLE_X64="0")
    res = subprocess.run(
        [sys.executable, "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert res.returncode == 0, res.stderr
    amax, feas = map(float, res.stdout.split())
    spec = _small_fig5().spec
    ds = sw.compute(spec)
    assert abs(amax - float(ds.a_max.max())) < 1e-3 * amax
    assert abs(feas - float(ds.feasible.mean())) < 0.02
    json.dumps(ds.attrs)  # attributes are plain JSON
