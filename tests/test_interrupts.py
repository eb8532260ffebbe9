"""Ctrl-C and SIGTERM at any moment (start-up, compilation, computation, late in the writing)
end a command with exit 130, one message (with the resume hint where a store holds chunks), no
traceback and no crash; the store left behind resumes to the one an uninterrupted run writes.
Each moment is tried twice, as two subprocesses at once (10 times until 0.3: the suite must
stay under 20 min)."""

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import zarr

ROOT = Path(__file__).resolve().parent.parent
FIG5 = str(ROOT / "sweeps" / "fig5_fig6.toml")
SWEEP = [
    "sweep",
    FIG5,
    "--set",
    "grid.x.num=121",
    "--set",
    "grid.y.num=161",
    "--chunk-items",
    "161",
    "--no-progress",
]
TOTAL = 2 * 121  # chunks (481 columns, then 241, until the suite had to fit 20 min)
RUNS = 2


def _done(path: Path) -> int:
    try:
        record = path / "_jaxcable" / "chunk_done"
        return int(np.asarray(zarr.open_array(str(record), mode="r")[...]).sum())
    except Exception:  # noqa: BLE001 - not there yet
        return 0


def _interrupt(tmp: Path, args: list[str], moment, sig=signal.SIGINT, timeout=240, env=None):
    """Run the CLI (in ``env``), wait for ``moment(err_text, elapsed)`` to hold, send ``sig``;
    returns ``(returncode, stderr, moment reached)``."""
    err_file = tmp / "err.txt"
    with open(err_file, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "jaxcable.cli", *args],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=env,
        )
        t0 = time.time()
        reached = False
        while proc.poll() is None and time.time() - t0 < timeout:
            if moment(err_file.read_text(), time.time() - t0):
                reached = True
                break
            time.sleep(0.01)
        proc.send_signal(sig)
        rc = proc.wait(timeout=120)
    return rc, err_file.read_text(), reached


def _check(rc, err, *, resumable: bool):
    assert rc == 130, f"exit {rc}:\n{err}"
    assert "Traceback" not in err and "Segmentation" not in err and "core dumped" not in err, err
    assert err.strip().splitlines()[-1].startswith("jaxcable: interrupted"), err
    if resumable:
        assert "run the same command to resume" in err, err


#: moment -> whether chunks may be on disk when it comes.
MOMENTS = {"start-up": False, "compile": False, "compute": True, "late": True}


def _moment(name: str, i: int, path: Path):
    """The condition on ``(stderr, seconds)`` at which run ``i`` is interrupted."""
    if name == "start-up":  # inside Python's and JAX's imports, staggered over the runs
        return lambda err, dt: dt > 0.15 + 0.1 * i
    if name == "compile":  # the progress line is printed before the first chunk compiles
        return lambda err, dt: "limit pairs" in err
    if name == "compute":  # a few chunks on disk
        return lambda err, dt: _done(path) >= 3
    return lambda err, dt: _done(path) >= 80 + 10 * i  # late: a third of the way through


def _sweep_runs(tmp_path, name: str, sig=signal.SIGINT, runs=RUNS, attempts=3):
    def one(i):
        for attempt in range(attempts):
            folder = tmp_path / f"{name}{i}-{attempt}"
            folder.mkdir()
            path = folder / "m.zarr"
            rc, err, reached = _interrupt(
                folder, [*SWEEP, "--out", str(path)], _moment(name, i, path), sig
            )
            # A sweep that finished before this process saw its moment (the whole sweep
            # computes in 1.5-4 s here; a poll of the store can stall that long under the
            # suite's load) did not test the moment: run it again.
            missed = name in ("compute", "late") and (not reached or _done(path) == TOTAL)
            if not missed:
                break
        return path, rc, err, reached

    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(one, range(runs)))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    out = subprocess.run(
        [sys.executable, "-m", "jaxcable.cli", *SWEEP, "--out", str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    return path


def _resume_equals(path: Path, reference: Path):
    out = subprocess.run(
        [sys.executable, "-m", "jaxcable.cli", *SWEEP, "--out", str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    a, b = zarr.open_group(str(path), mode="r"), zarr.open_group(str(reference), mode="r")
    assert dict(a.attrs) == dict(b.attrs)
    for name in ("a_min", "a_max", "feasible"):
        np.testing.assert_array_equal(a[name][...], b[name][...], err_msg=name)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(MOMENTS))
def test_sweep_interrupted_with_ctrl_c(tmp_path, reference, name):
    runs = _sweep_runs(tmp_path, name)
    for path, rc, err, reached in runs:
        _check(rc, err, resumable=MOMENTS[name] and _done(path) > 0)
        if name in ("compute", "late"):
            assert reached and 0 < _done(path) < TOTAL, (name, _done(path))
    # The store one of them left behind resumes to the uninterrupted store.
    path = next((p for p, *_ in runs if p.exists()), None)
    if path is not None:
        _resume_equals(path, reference)


@pytest.mark.slow
def test_sweep_terminated(tmp_path, reference):
    runs = _sweep_runs(tmp_path, "compute", sig=signal.SIGTERM, runs=2)
    for path, rc, err, reached in runs:
        _check(rc, err, resumable=True)
        assert reached and 0 < _done(path) < TOTAL
    _resume_equals(runs[0][0], reference)


@pytest.mark.slow
def test_simulate_and_study_interrupted(tmp_path):
    case = str(ROOT / "sweeps" / "paper_case.toml")
    study = str(ROOT / "sweeps" / "failure_study_small.toml")
    for i, sig in enumerate((signal.SIGINT, signal.SIGTERM)):
        # simulate, while it compiles (the "compiling" line): nothing was written.
        rc, err, reached = _interrupt(
            tmp_path,
            ["simulate", case, "--progress", "--out", str(tmp_path / f"r{i}.zarr")],
            lambda err, dt: "compiling" in err,
            sig,
        )
        _check(rc, err, resumable=False)
        assert reached and "nothing was written" in err
        assert not (tmp_path / f"r{i}.zarr").exists()
    path = tmp_path / "s.zarr"
    rc, err, reached = _interrupt(
        tmp_path,
        [
            "study",
            study,
            "--no-progress",
            "--out",
            str(path),
            "--set",
            'planning.variants=["actuator"]',
            "--set",
            "run.batch_states=16",  # one chunk per batch: the run is interrupted between two
        ],
        lambda err, dt: _done(path) >= 1,
        # One JAX device, as tests/test_float32.py's float64 study of these states: the same
        # compiled program (batches of 16 states, the session's compilation cache serves it).
        env=dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1"),
    )
    _check(rc, err, resumable=True)
    assert reached


def test_a_signal_once_the_command_is_over_keeps_its_exit_code():
    # After the last line of output Python and XLA tear down for 0.1-0.5 s; Python resets its
    # signal handlers to the system's default then, and a Ctrl-C there killed the process
    # without a message (exit -2: a flaky failure of the "late" sweep above, whose sweep had
    # finished). The command line ignores signals once its command is over.
    for delay in (0.01, 0.05, 0.15):
        proc = subprocess.Popen(
            [sys.executable, "-m", "jaxcable.cli", "info"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for line in proc.stdout:
            if line.startswith("example files"):  # info's last line
                break
        time.sleep(delay)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, (delay, alive, proc.returncode, err)
