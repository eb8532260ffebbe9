"""The command line's edges, as a new user meets them: every bad input is one `error:` line
that names the file or flag, the field and the fix, exit 2, no traceback, and nothing around it
written, moved or deleted. Each case runs ``jaxcable.cli.main`` in a folder of its own."""

import contextlib
import io
import os
import re
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"
FIG5 = str(SWEEPS / "fig5_fig6.toml")
CASE = str(SWEEPS / "paper_case.toml")
STUDY = str(SWEEPS / "failure_study_small.toml")
CUBE8 = str(SWEEPS / "cube8_single.toml")
ROBOT = SWEEPS / "robots" / "paper.toml"


def _robot_file(anchors, extra=""):
    text = ROBOT.read_text()
    return re.sub(r"anchors = \[.*?\n\]", f"anchors = {anchors}", text, flags=re.S) + extra


def _case_with_robot(robot_name, extra=""):
    return (
        Path(CASE).read_text().replace('file = "robots/paper.toml"', f'file = "{robot_name}"')
        + extra
    )


#: name -> (argv, fragments the error line must contain, files to create first {name: text};
#: a text of None makes a folder, "STORE:<sweep args>" a finished sweep store).
CASES = {
    # limits
    "limits: 3-cable robot, a cable broken": (
        ["limits", "--robot", "r3.toml", "--broken", "1"],
        ["--broken", "fewer than 3"],
        {"r3.toml": _robot_file("[[0, 0, 1], [2.4, 0, 1], [1.2, 1.6, 1]]")},
    ),
    "limits: broken out of range": (["limits", "--broken", "7"], ["--broken", "1..4"], {}),
    "limits: NaN safe pose": (["limits", "--sp", "nan", "0", "0"], ["--sp", "finite"], {}),
    "limits: safe pose outside the frame": (
        ["limits", "--sp", "5", "5", "5"],
        ["--sp", "outside the frame", "move the safe pose"],
        {},
    ),
    "limits: infinite speed": (["limits", "--speed", "inf"], ["--speed", "finite"], {}),
    "limits: one point": (["limits", "--points", "1"], ["--points", "at least 2"], {}),
    "limits: start at the safe pose": (
        ["limits", "--start", "0.55", "0.6", "0.3"],
        ["--start and --sp coincide"],
        {},
    ),
    "limits: missing robot file": (
        ["limits", "--robot", "nope.toml"],
        ["nope.toml", "cannot read"],
        {},
    ),
    "limits: collinear anchors": (
        ["limits", "--robot", "line.toml"],
        ["line.toml", "anchors", "one line"],
        {"line.toml": _robot_file("[[0, 0, 1], [1, 0, 1], [2, 0, 1], [3, 0, 1]]")},
    ),
    "limits: duplicate anchors": (
        ["limits", "--robot", "dup.toml"],
        ["dup.toml", "anchors", "coincide"],
        {"dup.toml": _robot_file("[[0, 0, 1], [0, 0, 1], [2.4, 1.6, 1], [0, 1.6, 1]]")},
    ),
    "limits: robot file with a NaN": (
        ["limits", "--robot", "nan.toml"],
        ["nan.toml", "[robot] mass", "finite"],
        {"nan.toml": ROBOT.read_text().replace("mass = 3.0", "mass = nan")},
    ),
    # sweep: files and overrides
    "sweep: missing file": (
        ["sweep", "none.toml", "--out", "m.zarr"],
        ["none.toml", "cannot read"],
        {},
    ),
    "sweep: a folder as the file": (
        ["sweep", "d", "--out", "m.zarr"],
        ["d", "is a directory"],
        {"d": None},
    ),
    "sweep: not TOML": (
        ["sweep", "bad.toml", "--out", "m.zarr"],
        ["bad.toml", "not valid TOML"],
        {"bad.toml": "[grid\nx = 1"},
    ),
    "sweep: NaN speed": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "motion.speed=nan"],
        ["--set motion.speed=nan", "finite"],
        {},
    ),
    "sweep: empty axis": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "grid.x.num=0"],
        ["--set grid.x.num=0", "num"],
        {},
    ),
    "sweep: tau_max below tau_min": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "robot.tau_max=1"],
        ["--set robot.tau_max=1", "tau_max >= tau_min"],
        {},
    ),
    "sweep: three anchors, a cable broken": (
        [
            "sweep",
            FIG5,
            "--out",
            "m.zarr",
            "--set",
            "robot.anchors=[[0,0,1],[2.4,0,1],[1.2,1.6,1]]",
        ],
        ["broken", "3 cables"],
        {},
    ),
    "sweep: NaN safe pose": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "direction.towards=[nan, 0.6, 0.3]"],
        ["--set direction.towards", "finite"],
        {},
    ),
    "sweep: safe pose outside the frame": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "direction.towards=[5, 5, 0.3]"],
        ["--set direction.towards", "outside the frame"],
        {},
    ),
    "sweep: negative drum radius": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "robot.rho=-1"],
        ["--set robot.rho=-1", "drum radius"],
        {},
    ),
    "sweep: unknown method": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", 'variant.method="qp"'],
        ["variant", "method", '"exact" or "iterative"'],
        {},
    ),
    "sweep: unknown table": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "colour.x=1"],
        ["unknown", "colour"],
        {},
    ),
    "sweep: override without a value": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "grid.x"],
        ["--set", "KEY=VALUE"],
        {},
    ),
    "sweep: override that is not TOML": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "variant.method=qp"],
        ["--set variant.method=qp", "quote strings"],
        {},
    ),
    "sweep: swept parameter invalid": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "params.c_min=[-2, 3]"],
        ["--set params.c_min", "c_min"],
        {},
    ),
    "sweep: zero chunk size": (
        ["sweep", FIG5, "--out", "m.zarr", "--chunk-items", "0"],
        ["--chunk-items", "positive"],
        {},
    ),
    # sweep: output locations (checked before any work; nothing around them touched)
    "sweep: out under a file": (
        ["sweep", FIG5, "--out", "notes.txt/s.zarr"],
        ["notes.txt", "is a file"],
        {"notes.txt": "keep"},
    ),
    "sweep: out is a file, overwrite": (
        ["sweep", FIG5, "--out", "notes.txt", "--overwrite"],
        ["notes.txt", "is a file"],
        {"notes.txt": "keep"},
    ),
    "sweep: out is a foreign folder, overwrite": (
        ["sweep", FIG5, "--out", "thesis", "--overwrite"],
        ["thesis", "not a jaxcable store"],
        {
            "thesis": None,
            "thesis/thesis.tex": "\\documentclass{book}",
            "thesis/other.zarr": None,
            "thesis/other.zarr/zarr.json": "{}",
        },
    ),
    "sweep: out is another sweep's store": (
        ["sweep", FIG5, "--out", "m.zarr", "--set", "grid.x.num=5", "--set", "grid.y.num=3"],
        ["holds a different sweep", "--overwrite"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "sweep: a store with foreign files, overwrite": (
        ["sweep", FIG5, "--out", "m.zarr", "--overwrite", "--set", "grid.x.num=5"],
        ["m.zarr", "thesis.tex", "refusing"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4", "m.zarr/thesis.tex": "mine"},
    ),
    "sweep: corrupt store": (
        ["sweep", FIG5, "--out", "c.zarr"],
        ["c.zarr", "not a jaxcable store"],
        {"c.zarr": None, "c.zarr/zarr.json": "{not json"},
    ),
    # plot
    "plot: unknown image type": (
        ["plot", "m.zarr", "--out", "m.xyz"],
        ["--out m.xyz", "image type"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "plot: zero dpi": (
        ["plot", "m.zarr", "--out", "m.png", "--dpi", "0"],
        ["--dpi", "positive"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "plot: no store": (
        ["plot", "none.zarr", "--out", "m.png"],
        ["none.zarr", "not a jaxcable store"],
        {},
    ),
    "plot: corrupt store": (
        ["plot", "c.zarr", "--out", "m.png"],
        ["c.zarr", "not a jaxcable store"],
        {"c.zarr": None, "c.zarr/zarr.json": "garbage"},
    ),
    "plot: NaN selection": (
        ["plot", "m.zarr", "--out", "m.png", "--sel", "z=nan"],
        ["--sel 'z=nan'", "finite"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "plot: unknown variable": (
        ["plot", "m.zarr", "--out", "m.png", "--var", "a_mid"],
        ["var", "a_mid"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "plot: unknown dimension": (
        ["plot", "m.zarr", "--out", "m.png", "--sel", "height=1"],
        ["height", "no dimension"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    "plot: out is a folder": (
        ["plot", "m.zarr", "--out", "pics.png"],
        ["--out pics.png", "is a folder"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4", "pics.png": None},
    ),
    "plot: out under a file": (
        ["plot", "m.zarr", "--out", "notes.txt/m.png"],
        ["notes.txt", "is a file"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4", "notes.txt": "keep"},
    ),
    # simulate
    "simulate: 3-cable robot": (
        ["simulate", "c3.toml"],
        ["c3.toml", "[robot] broken", "3 cables"],
        {
            "r3.toml": _robot_file("[[0, 0, 1], [2.4, 0, 1], [1.2, 1.6, 1]]"),
            "c3.toml": _case_with_robot("r3.toml").replace("broken = 3", "broken = 1"),
        },
    ),
    "simulate: 8-cable robot, iterative connecting path": (
        ["simulate", "c8.toml", "--set", 'strategy.connecting="iterative"'],
        ["connecting", "3 live cables", 'connecting = "lp"'],
        {
            "r8.toml": _robot_file(
                "[[0,0,0],[2,0,0],[2,2,0],[0,2,0],[0,0,2],[2,0,2],[2,2,2],[0,2,2]]"
            ),
            "c8.toml": _case_with_robot("r8.toml"),
        },
    ),
    "simulate: NaN failure velocity": (
        ["simulate", CASE, "--set", "failure.velocity=[nan, 0, 0]"],
        ["--set failure.velocity", "finite"],
        {},
    ),
    "simulate: failure outside the frame": (
        ["simulate", CASE, "--set", "failure.position=[5, 5, 0.3]"],
        ["--set failure.position", "outside the frame", "move the failure position"],
        {},
    ),
    "simulate: NaN safe pose": (
        ["simulate", CASE, "--set", "safe_pose.position=[nan, 0.6, 0.3]"],
        ["--set safe_pose.position", "finite"],
        {},
    ),
    "simulate: safe pose outside the residual workspace": (
        ["simulate", CASE, "--set", "safe_pose.position=[2.3, 1.5, 0.3]"],
        ["--set safe_pose.position", "residual static workspace"],
        {},
    ),
    "simulate: duration before the failure": (
        ["simulate", CASE, "--set", "simulation.duration=0.4"],
        ["--set simulation.duration", "failure time"],
        {},
    ),
    "simulate: unknown connecting path": (
        ["simulate", CASE, "--set", 'strategy.connecting="qp"'],
        ["strategy.connecting", '"lp" or "iterative"'],
        {},
    ),
    "simulate: negative gain": (
        ["simulate", CASE, "--set", "control.kp=-1"],
        ["--set control.kp=-1", "positive"],
        {},
    ),
    "simulate: no motor inertia": (
        ["simulate", CASE, "--set", "robot.jm=0"],
        ["--set robot.jm=0", "jm", "positive motor inertia"],
        {},
    ),
    "simulate: unknown table": (
        ["simulate", "u.toml"],
        ["u.toml", "unknown table", "docs/recovery.md"],
        {"u.toml": _case_with_robot(str(ROBOT)) + "\n[colour]\nx = 1\n"},
    ),
    "simulate: missing key points to its doc": (
        ["simulate", "m.toml"],
        ["m.toml", "[failure]", "missing key 'time'", "docs/recovery.md"],
        {"m.toml": _case_with_robot(str(ROBOT)).replace("time = 0.5", "")},
    ),
    "simulate: out under a file": (
        ["simulate", CASE, "--out", "notes.txt/r.zarr"],
        ["notes.txt", "is a file"],
        {"notes.txt": "keep"},
    ),
    "simulate: out is a foreign folder, overwrite": (
        ["simulate", CASE, "--out", "thesis", "--overwrite"],
        ["thesis", "not a jaxcable store"],
        {"thesis": None, "thesis/thesis.tex": "mine"},
    ),
    # study
    "study: no states": (
        ["study", STUDY, "--out", "s.zarr", "--set", "states.count=0"],
        ["--set states.count=0", ">= 1"],
        {},
    ),
    "study: broken cable out of range": (
        ["study", STUDY, "--out", "s.zarr", "--set", "states.broken=[5]"],
        ["--set states.broken", "1..4"],
        {},
    ),
    "study: 8 cables, no residual workspace at the SP height": (
        ["study", CUBE8, "--out", "s.zarr", "--set", "safe_pose.height=5.0"],
        ["--set safe_pose.height=5.0", "no point at the height", "choose another height"],
        {},
    ),
    "study: 8 cables, an SP outside a residual workspace": (
        ["study", CUBE8, "--out", "s.zarr", "--set", "safe_pose.height=1.99"],
        ["--set safe_pose.height", "not in the residual static workspace with cable 1 broken"],
        {},
    ),
    "study: two broken cables of a 4-cable robot": (
        ["study", STUDY, "--out", "s.zarr", "--set", "states.broken=[[1, 2]]"],
        ["--set states.broken", "4 cables with two broken leave 2 live", "5 or more cables"],
        {},
    ),
    "study: a pair of one cable": (
        ["study", CUBE8, "--out", "s.zarr", "--set", "states.broken=[[3, 3]]"],
        ["--set states.broken", "pairs of two different cables"],
        {},
    ),
    "study: unknown planning variant": (
        ["study", STUDY, "--out", "s.zarr", "--set", 'planning.variants=["previous"]'],
        ["--set planning.variants", "previous"],
        {},
    ),
    "study: empty speed range": (
        ["study", STUDY, "--out", "s.zarr", "--set", "states.speed={min = 1.0, max = 0.0}"],
        ["--set states.speed", "empty range"],
        {},
    ),
    "study: trajectories of no state": (
        ["study", STUDY, "--out", "s.zarr", "--keep-trajectories", "999"],
        ["--keep-trajectories", "do not exist"],
        {},
    ),
    "study: zero chunk size": (
        ["study", STUDY, "--out", "s.zarr", "--chunk-states", "0"],
        ["--chunk-states", "positive"],
        {},
    ),
    "study: zero states per batch": (
        ["study", STUDY, "--out", "s.zarr", "--set", "run.batch_states=0"],
        ["--set run.batch_states", "integer >= 1"],
        {},
    ),
    "study: NaN safe pose": (
        ["study", STUDY, "--out", "s.zarr", "--set", "safe_pose.position=[nan, 0, 0]"],
        ["--set safe_pose.position", "finite"],
        {},
    ),
    "study: bad --dtype": (
        ["study", STUDY, "--out", "s.zarr", "--dtype", "float16"],
        ["dtype", "'float16'", "--dtype float32"],
        {},
    ),
    "study: bad [run] dtype": (
        ["study", STUDY, "--out", "s.zarr", "--set", 'run.dtype="half"'],
        ["run.dtype", '"float32"'],
        {},
    ),
    "study: out is a sweep store": (
        ["study", STUDY, "--out", "m.zarr"],
        ["m.zarr", "jaxcable-sweep"],
        {"m.zarr": "STORE:--set grid.x.num=5 --set grid.y.num=4"},
    ),
    # the rest
    "no command": ([], ["a command is required"], {}),
    "example: unknown name": (["example", "nope"], ["nope", "no such example"], {}),
    "figures: missing folder": (["figures", "--sweeps", "nowhere"], ["--sweeps nowhere"], {}),
}


def _snapshot(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): (p.is_dir(), None if p.is_dir() else p.read_bytes())
        for p in sorted(folder.rglob("*"))
    }


def _main(argv, cwd: Path) -> tuple[int, str, str]:
    """``jaxcable.cli.main(argv)`` in this process, in ``cwd``: ``(exit code, stdout,
    stderr)``; an exception that escapes it is a traceback on stderr (the test fails on it).
    In-process, the 68 cases cost seconds; the real processes (start-up, signals) are tested
    in tests/test_interrupts.py."""
    from jaxcable.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as stop:  # argparse's errors
                rc = stop.code if isinstance(stop.code, int) else 1
            except Exception:  # noqa: BLE001 - reported as the test's failure
                traceback.print_exc()
                rc = 1
    finally:
        os.chdir(here)
    return rc, out.getvalue(), err.getvalue()


def _make_store(folder: Path, name: str, sets: str) -> None:
    rc, _, err = _main(
        ["sweep", FIG5, "--out", str(folder / name), "--no-progress", *sets.split()], folder
    )
    assert rc == 0, err


def _run_case(item, base: Path):
    name, (argv, _, files) = item
    folder = base / f"case{list(CASES).index(name)}"
    folder.mkdir()
    for rel, text in files.items():
        path = folder / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if text is None:
            path.mkdir(exist_ok=True)
        elif text.startswith("STORE:"):
            _make_store(folder, rel, text[len("STORE:") :])
        else:
            path.write_text(text)
    before = _snapshot(folder)
    rc, out, err = _main(argv, folder)
    return name, rc, out, err, before, _snapshot(folder)


@pytest.fixture(scope="module")
def results(tmp_path_factory, monkeypatch_module):
    monkeypatch_module.setenv("COLUMNS", "200")
    base = tmp_path_factory.mktemp("cli_errors")
    runs = [_run_case(item, base) for item in CASES.items()]
    return {name: rest for name, *rest in runs}


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


def test_the_table_is_large_enough():
    assert len(CASES) >= 50


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_clear_line(results, name):
    rc, out, err, before, after = results[name]
    assert rc == 2, f"exit {rc}\n{err}"
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    for fragment in CASES[name][1]:
        assert fragment in lines[0], f"{fragment!r} not in: {lines[0]}"
    # Nothing computed, written, moved or deleted around it.
    assert after == before, sorted(set(after) ^ set(before))


def test_the_command_line_sets_glibcs_malloc_top_pad():
    """``M_TOP_PAD`` set where the C library is glibc (mallopt answers 1), nothing elsewhere."""
    import platform
    import sys

    from jaxcable import cli

    glibc = sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"
    assert cli._tune_malloc() is glibc
