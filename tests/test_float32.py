"""Failure studies in float32 (``dtype="float32"``, ``--dtype float32``) against float64: the
store's dtypes, the agreement of the verdict flags and of the metrics, the refusals.

The first 16 states of ``sweeps/failure_study_small.toml`` with one planning variant
(``actuator``: the connecting-path LP, the exact limits with the torque rows) and the file's
2 s: two compilations (float32, float64), shared by the command-line run through the
session's compilation cache.
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxcable.errors import ConfigError, InputError, StoreError
from jaxcable.io.store import open_study
from jaxcable.io.study_file import load_study
from jaxcable.recovery.metrics import SUMMARY_FIELDS
from jaxcable.runs import programs, run_study

ROOT = Path(__file__).resolve().parent.parent
STUDY = str(ROOT / "sweeps" / "failure_study_small.toml")
SET = ["states.count=16", 'planning.variants=["actuator"]']

#: Verdict flags that may differ between float32 and float64 on the 16 states: measured 0 of
#: 16 (clean, reached_sp, limits_violated, connect_timeout); a state at a limit's edge may flip,
#: so the bound allows one.
MAX_FLIPS = 1
#: Metric tolerances, where both dtypes give the same clean verdict. Measured maxima on the 16
#: states: final_position_error_m 1.3e-6 m, recovery_time_s 2e-7 s, max_torque_demand_Nm
#: 2.2e-4 N m, min_live_tension_N 7.9e-3 N. Each bound is ~10-100x that: positions to 1e-4 m
#: (0.1 mm), times to one control step (1 ms), torques to 1e-2 N m (0.3 % of c_max), tensions
#: to 0.1 N (0.1 % of tau_max).
ATOL = {
    "final_position_error_m": 1e-4,
    "recovery_time_s": 1e-3,
    "max_torque_demand_Nm": 1e-2,
    "min_live_tension_N": 0.1,
}
FLAGS = ("clean", "reached_sp", "limits_violated", "connect_timeout")


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    spec = load_study(STUDY, SET).spec
    out = {}
    for dtype in ("float64", "float32"):
        path = tmp_path_factory.mktemp("float32") / f"{dtype}.zarr"
        run_study(dataclasses.replace(spec, dtype=dtype), path, chunk_states=16, progress=False)
        out[dtype] = (path, open_study(path).load())
    return spec, out


def test_float32_store_holds_float32(stores):
    _, out = stores
    ds32, ds64 = out["float32"][1], out["float64"][1]
    assert ds32.attrs["dtype"] == "float32" and ds64.attrs["dtype"] == "float64"
    floats = [n for n in SUMMARY_FIELDS if ds64[n].dtype.kind == "f"]
    assert len(floats) > 20
    for name in floats:
        assert ds32[name].dtype == np.float32, name
        assert ds64[name].dtype == np.float64, name
    for name in ("clean", "replans", "simulated"):
        assert ds32[name].dtype == ds64[name].dtype, name
    assert bool(ds32.simulated.all())


def test_flags_and_metrics_agree_with_float64(stores):
    _, out = stores
    ds32, ds64 = out["float32"][1], out["float64"][1]
    for name in FLAGS:
        flips = int((ds32[name].values != ds64[name].values).sum())
        assert flips <= MAX_FLIPS, (name, flips)
    same = ds32.clean.values == ds64.clean.values
    for name, atol in ATOL.items():
        a, b = ds32[name].values[same], ds64[name].values[same].astype(np.float32)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        np.testing.assert_allclose(a, b, rtol=0, atol=atol, equal_nan=True, err_msg=name)


def test_cli_dtype_flag_and_refusals(stores, tmp_path):
    spec, out = stores
    # One device, as this process: the same program, which the session's shared compilation
    # cache can serve (measured: both command-line runs together ~11 s).
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    cli = [sys.executable, "-m", "jaxcable.cli", "study", STUDY, "--no-progress"]
    for s in SET:
        cli += ["--set", s]
    path = tmp_path / "cli32.zarr"

    def run(dtype, out=path):
        return subprocess.run(
            [*cli, "--dtype", dtype, "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
            cwd=ROOT,
        )

    res = run("float32")
    assert res.returncode == 0, res.stderr
    ds = open_study(path).load()
    assert ds.attrs["dtype"] == "float32"
    for name in SUMMARY_FIELDS:  # the flag gives the library's float32 store
        np.testing.assert_array_equal(ds[name].values, out["float32"][1][name].values, name)
    # The run recorded its program (a float32 trace: 64-bit types off) under its name; the
    # next run of the same command loads it ahead, in a thread, and gives the same store.
    hints = Path(os.environ["JAXCABLE_CACHE_DIR"]) / programs.FOLDER / "hints"
    records = [json.loads(h.read_text()) for h in hints.glob("*.json")]
    assert any(r["x64"] is False and r["devices"] == [0] for r in records), records
    again = tmp_path / "again.zarr"
    res = run("float32", again)
    assert res.returncode == 0, res.stderr
    ds = open_study(again).load()
    for name in SUMMARY_FIELDS:
        np.testing.assert_array_equal(ds[name].values, out["float32"][1][name].values, name)

    # Resuming with another dtype: one line, before any work, the store untouched.
    before = sorted(p.name for p in path.rglob("*"))
    res = run("float64")
    assert res.returncode == 2, res.stderr
    lines = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1 and "float32" in lines[0] and "--dtype float32" in lines[0], res.stderr
    assert sorted(p.name for p in path.rglob("*")) == before
    with pytest.raises(StoreError, match="holds a float32 study, not a float64 one"):
        run_study(spec, out["float32"][0], chunk_states=16, progress=False)
    with pytest.raises(StoreError, match="holds a float64 study, not a float32 one"):
        run_study(
            dataclasses.replace(spec, dtype="float32"),
            out["float64"][0],
            chunk_states=16,
            progress=False,
        )


def test_bad_dtype_is_refused():
    spec = load_study(STUDY, SET).spec
    with pytest.raises(InputError, match=r"dtype: expected one of \['float64', 'float32'\]"):
        dataclasses.replace(spec, dtype="float16")
    with pytest.raises(ConfigError, match=r'run.dtype.*"float32"'):
        load_study(STUDY, [*SET, 'run.dtype="float16"'])
    assert load_study(STUDY, [*SET, 'run.dtype="float32"']).spec.dtype == "float32"
    # float32 is part of what the store's fingerprint identifies; float64's is as before.
    assert dataclasses.replace(spec, dtype="float32").fingerprint() != spec.fingerprint()
