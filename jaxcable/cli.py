r"""The ``jaxcable`` command line: argparse, exit codes and the command line's wording only.

Subcommands (``jaxcable COMMAND --help`` for each):

* ``limits``: acceleration limits along a straight line towards a safe pose (a table).
* ``sweep CONFIG --out STORE``: a sweep file into a resumable Zarr store.
* ``study STUDY --out STORE``: a failure study (many failure states, the planning variants)
  into a resumable Zarr store.
* ``simulate CASE``: the recovery end to end for one failure case (summary, time series).
* ``tune TUNE --out DIR``: tune safe poses, actuator or strategy floats by gradients (after a
  screen of candidate designs with ``--screen N``), judged on held-out failure states.
* ``sensitivity SENS --out DIR``: elasticities of the recovery metrics, checked by finite
  differences.
* ``plot STORE --out FILE``: a sweep, study or rollout store drawn into an image.
* ``figures``: regenerate ``figures/*.png`` and the README's paper comparisons.
* ``info``: versions, JAX backend and devices, float64, the compilation cache.
* ``example [NAME]``: list the shipped example files, or copy one (and its robot).

Exit codes: 0 done; 2 a user error (one ``jaxcable: error:`` line naming the file or flag, the
field and the fix; nothing computed, nothing written); 3 ``simulate``: the strategy did not
reach the safe pose; 130 interrupted (Ctrl-C or SIGTERM; a store keeps its finished chunks and
the same command resumes it; once the command is over, a signal while the process exits is
ignored and the exit code stays the command's). Anything else is a bug: it shows its
traceback (please report it with ``jaxcable info``).

At start-up the command line (not the library) configures JAX: float64; the persistent
compilation cache in ``$JAXCABLE_CACHE_DIR`` (default ``~/.cache/jaxcable/xla``; ``--no-cache``
or ``JAXCABLE_NO_CACHE=1`` turn it off), beside which the traced programs are kept
(:mod:`jaxcable.runs.programs`); and on a CPU-only machine one JAX device per core
(``XLA_FLAGS=--xla_force_host_platform_device_count``, unless set), so that batches shard over
every core; and glibc's allocator grows its heaps in 64 MiB steps (:func:`_tune_malloc`: XLA
loads a cached program faster). User-facing cable numbers are 1-based as in the paper ("cable 3").
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from jaxcable.errors import ConfigError, JaxcableError

PAPER_SP = (0.55, 0.6, 0.3)
PAPER_FAILURE_POINT = (1.85, 0.55, 0.3)
EXIT_USER_ERROR = 2
#: ``simulate``: the strategy ended off the safe pose (5 mm, 1 cm/s).
EXIT_NOT_REACHED = 3
EXIT_INTERRUPTED = 130

#: What to say when interrupted (set once a command has something to resume).
_RESUME: dict[str, str | None] = {"hint": None}
_IMAGE_TYPES = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "ps", "tif", "tiff", "webp")


def _on_signal(signum, frame):
    """Ctrl-C and SIGTERM leave at once, whatever runs: raising ``KeyboardInterrupt`` instead
    would surface inside an extension's initialisation as an ``ImportError`` (Ctrl-C while JAX
    imports) or unwind through code that holds XLA buffers. Leaving mid-write is safe: a chunk
    is recorded as done only after its data is written."""
    _exit_interrupted()


def _exit_interrupted() -> None:
    r"""Say what happened and leave at once: ``os._exit`` skips the interpreter's teardown, so
    no XLA thread still running a dispatched chunk can crash the exit (the segfaults of 0.1),
    and a store keeps every chunk recorded as done (the one in flight is computed again)."""
    hint = _RESUME["hint"]
    # On a new line: after the terminal's "^C", or a line the signal cut short.
    msg = "\njaxcable: interrupted" + (f"; {hint}" if hint else "; nothing was written")
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    with contextlib.suppress(Exception):
        print(msg, file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


def _version() -> str:
    from jaxcable._version import __version__

    return __version__


# --------------------------------------------------------------------------- parser


def _add_set(parser: argparse.ArgumentParser, kind: str, example: str) -> None:
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help=f"override a {kind}-file value (TOML syntax), e.g. --set {example}; repeatable",
    )


def _add_cluster(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group(
        "where the chunks run (default: this process; docs/cluster.md)"
    ).add_mutually_exclusive_group()
    g.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="a local Dask cluster of N worker processes (needs the [cluster] extra)",
    )
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (needs the [cluster] extra)",
    )
    g.add_argument(
        "--shard",
        default=None,
        metavar="K/N",
        help="only the chunks k with k %% N == K (0 <= K < N): one task of a job array",
    )


def _where(args, parser):
    r"""``(dask, shard)`` from --workers / --scheduler / --shard, checked before any work."""
    from jaxcable.errors import InputError
    from jaxcable.runs.engine import DaskTarget, parse_shard

    dask = shard = None
    try:
        if args.workers is not None or args.scheduler is not None:
            dask = DaskTarget(address=args.scheduler, workers=args.workers)
        if args.shard is not None:
            shard = parse_shard(args.shard)
    except InputError as err:
        flag = {"workers": "--workers", "shard": "--shard"}.get(err.field, "--scheduler")
        parser.error(f"{flag}: {str(err).split(': ', 1)[-1]}")
    if dask is not None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            parser.error(
                "--workers/--scheduler: Dask is not installed; "
                "install it with: pip install 'jaxcable[cluster]'"
            )
    if shard is not None and args.overwrite:
        parser.error("--shard: --overwrite would erase the other shards' work; drop it")
    return dask, shard


def _add_progress(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--progress",
        dest="progress",
        action="store_const",
        const=True,
        default=None,
        help="show progress (default: only on a terminal)",
    )
    group.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const=False,
        help="no progress output",
    )


def _add_out(parser, what: str) -> None:
    parser.add_argument("--out", required=True, metavar="STORE", help=f"output Zarr store ({what})")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a jaxcable store of another result (never any other file or folder)",
    )


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use JAX's persistent compilation cache (also: JAXCABLE_NO_CACHE=1)",
    )
    parser = argparse.ArgumentParser(
        prog="jaxcable",
        description="Differentiable batch analysis of cable robots after a cable failure.",
        epilog="Exit codes: 0 done, 2 user error, 3 simulate: SP not reached, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"jaxcable {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    lim = sub.add_parser(
        "limits",
        parents=[common],
        help="acceleration limits along a line towards the safe pose (table)",
        description=(
            "Acceleration limits (eqs. 20-22 with the torque rows of eq. 17) at points on the "
            "straight line from --start to the safe pose --sp, along the direction towards "
            "the safe pose, with the end effector moving at --speed along that direction."
        ),
    )
    lim.add_argument("--robot", metavar="FILE", help="robot TOML file (default: the paper's)")
    lim.add_argument(
        "--broken",
        type=int,
        default=3,
        metavar="CABLE",
        help="broken cable, 1-based as in the paper (0: intact robot; default 3)",
    )
    lim.add_argument("--sp", type=float, nargs=3, default=PAPER_SP, metavar=("X", "Y", "Z"))
    lim.add_argument(
        "--start", type=float, nargs=3, default=PAPER_FAILURE_POINT, metavar=("X", "Y", "Z")
    )
    lim.add_argument("--points", type=int, default=7, help="points on the line (default 7)")
    lim.add_argument("--speed", type=float, default=0.0, help="speed towards the SP [m/s]")

    sw = sub.add_parser(
        "sweep",
        parents=[common],
        help="evaluate a sweep file into a resumable Zarr store",
        description=(
            "Evaluate the acceleration limits of a sweep file (docs/sweeps.md) into an xarray "
            "Zarr store, chunk by chunk. Interrupted, the same command resumes at the first "
            "missing chunk; only a jaxcable store is ever replaced (--overwrite)."
        ),
    )
    sw.add_argument("config", metavar="CONFIG", help="sweep TOML file (see sweeps/)")
    _add_out(sw, "directory")
    _add_set(sw, "sweep", "grid.x.num=2401")
    sw.add_argument(
        "--chunk-items",
        type=int,
        default=None,
        metavar="N",
        help="limit pairs per chunk (bounds memory; default from the file or 1048576)",
    )
    _add_cluster(sw)
    _add_progress(sw)

    st = sub.add_parser(
        "study",
        parents=[common],
        help="roll out a failure study into a resumable Zarr store",
        description=(
            "Roll out the recovery for every failure state of a study file (docs/studies.md) "
            "and every planning variant into an xarray Zarr store of metrics, chunk by chunk "
            "(progress in rollouts/s). Interrupted, the same command resumes."
        ),
    )
    st.add_argument(
        "config", metavar="STUDY", help="study TOML file (e.g. sweeps/failure_study.toml)"
    )
    _add_out(st, "directory")
    _add_set(st, "study", "safe_pose.position=[0.6,0.6,0.3]")
    st.add_argument(
        "--chunk-states",
        type=int,
        default=None,
        metavar="N",
        help="failure states per chunk (default from the file or 2048)",
    )
    st.add_argument(
        "--dtype",
        default=None,
        metavar="DTYPE",
        help="float64 or float32 for the rollouts and the stored metrics (default from the "
        "file's [run] dtype or float64; float32's error: docs/studies.md)",
    )
    st.add_argument(
        "--keep-trajectories",
        default="",
        metavar="I,J,...",
        help="also store the time series of these states (indices), decimated (--decimate)",
    )
    st.add_argument(
        "--decimate",
        type=int,
        default=10,
        metavar="K",
        help="keep every K-th control step of those time series (default 10)",
    )
    _add_cluster(st)
    _add_progress(st)

    for name, helptext, desc, example in (
        (
            "tune",
            "tune a design (safe poses, actuators, gains) by gradients",
            "Minimise the smooth recovery cost of a tuning file (docs/design.md) over its design "
            "variables by L-BFGS-B with forward-mode gradients through the batch rollout; "
            "every iterate into DIR/history.jsonl (interrupted, the same command resumes), "
            "then the initial and final designs judged on the same held-out failure states by "
            "full rollouts (paired) into DIR/result.json. With --screen N, N candidate designs "
            "are judged by their training clean share first and the best refined.",
            "optimizer.maxiter=5",
        ),
        (
            "sensitivity",
            "elasticities of the recovery metrics w.r.t. every parameter",
            "Elasticities d log metric / d log param of the recovery metrics over a batch of "
            "failure states (docs/design.md) by forward-mode Jacobians, each beside a central "
            "finite difference: DIR/sensitivity.csv, .md, .json and a tornado plot.",
            "states.count=16",
        ),
    ):
        dp = sub.add_parser(name, parents=[common], help=helptext, description=desc)
        dp.add_argument("config", metavar="FILE", help=f"{name} TOML file (sweeps/*.toml)")
        dp.add_argument("--out", required=True, metavar="DIR", help="output folder")
        dp.add_argument(
            "--overwrite",
            action="store_true",
            help="replace a jaxcable run folder of another file (never any other file)",
        )
        _add_set(dp, name, example)
        _add_progress(dp)
        if name == "tune":
            dp.add_argument(
                "--screen",
                type=int,
                metavar="N",
                help="screen N candidate designs by their training verdict first, then refine "
                "the best [screen] refine (default 3) by L-BFGS-B (the same as --set "
                "screen.count=N; 0: no screen)",
            )

    pl = sub.add_parser(
        "plot",
        parents=[common],
        help="draw a sweep, study or rollout store into an image",
        description=(
            "Sweeps: heat maps (Figs. 5-6) or lines (Fig. 7); studies: the outcome summary, or "
            "maps of the clean share or the recovery time over the failure position; rollouts "
            "(simulate --out): the panels of Figs. 9, 11-13. Dimensions other than those drawn "
            "need one value each: --sel NAME=VALUE (nearest coordinate)."
        ),
    )
    pl.add_argument("store", metavar="STORE", help="a Zarr store written by jaxcable")
    pl.add_argument("--out", required=True, metavar="FILE", help="image file (.png, .pdf, .svg)")
    pl.add_argument(
        "--var",
        default=None,
        help="sweeps: a_max (Fig. 5, default), a_min (Fig. 6), both, or a derivative "
        "(d_a_max_d_rho, ...); studies: summary (default), clean, recovery_time or "
        "survivability (the clean share per broken cable)",
    )
    pl.add_argument(
        "--sel",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="pick one value of an extra dimension (e.g. --sel rho=0.03); repeatable",
    )
    pl.add_argument("--dpi", type=int, default=150)

    sm = sub.add_parser(
        "simulate",
        parents=[common],
        help="simulate the recovery after a cable failure (summary, time series)",
        description=(
            "Closed-loop simulation of robot, actuators and recovery strategy for a failure "
            "case file (docs/recovery.md): nominal motion, failure, connecting path, straight "
            "line to the safe pose, hold. Exits 3 if the strategy did not reach the safe pose."
        ),
    )
    sm.add_argument(
        "config", metavar="CASE", help="failure-case TOML (e.g. sweeps/paper_case.toml)"
    )
    sm.add_argument("--out", metavar="STORE", help="write the time series (xarray Zarr store)")
    sm.add_argument("--summary-json", action="store_true", help="print the summary as one JSON")
    _add_set(sm, "case", "robot.c_min=-1.4")
    sm.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a jaxcable store at --out (never any other file or folder)",
    )
    _add_progress(sm)

    fg = sub.add_parser(
        "figures",
        parents=[common],
        help="regenerate figures/*.png and the README's paper comparisons",
        description=(
            "Run the shipped sweeps and cases, draw figures/fig5..fig15, and rewrite the "
            "generated comparison blocks of README.md from the results."
        ),
    )
    fg.add_argument(
        "--sweeps",
        default=None,
        metavar="DIR",
        help="the example files (default: ./sweeps, else the ones installed with jaxcable)",
    )
    fg.add_argument("--out-dir", default="figures", metavar="DIR", help="figures (figures/)")
    fg.add_argument(
        "--work",
        default=None,
        metavar="DIR",
        help="keep the stores here (default: a temporary directory, removed afterwards)",
    )
    fg.add_argument(
        "--readme",
        default="README.md",
        metavar="FILE",
        help="README whose generated blocks are rewritten ('' to skip; skipped if absent)",
    )
    fg.add_argument(
        "--study",
        default=None,
        metavar="STORE",
        help="a finished store of sweeps/failure_study.toml for the failure-study block "
        "(default: compute it, a few minutes; '' to skip the block)",
    )
    fg.add_argument(
        "--survivability",
        default=None,
        metavar="STORE",
        help="a store of sweeps/cube8_single.toml for the survivability table of "
        "docs/recovery.md and its plot (computed there if absent, ~17 min on 2 cores; "
        "resumed if partial; default: skip them)",
    )
    fg.add_argument(
        "--survivability-double",
        default=None,
        metavar="STORE",
        help="a store of sweeps/cube8_double.toml (every pair of cables broken) for the "
        "double-failure table of docs/recovery.md and its plot (computed there if absent; "
        "resumed if partial; default: skip them)",
    )
    _add_progress(fg)

    sub.add_parser(
        "info",
        parents=[common],
        help="versions, JAX backend and devices, float64, cache",
        description="Print what a bug report needs: versions, backend, devices, settings.",
    )
    ex = sub.add_parser(
        "example",
        help="list the shipped example files, or copy one",
        description=(
            "Without NAME: list the example sweep, case, study and robot files shipped with "
            "jaxcable. With NAME: copy it (and the robot files it uses) into --out."
        ),
    )
    ex.add_argument("name", nargs="?", metavar="NAME", help="an example (e.g. paper_case)")
    ex.add_argument("--out", default=".", metavar="DIR", help="where to copy it (default .)")
    return parser


# --------------------------------------------------------------------------- configuration


def cache_dir() -> Path | None:
    """The CLI's persistent compilation cache folder, or None when turned off."""
    if os.environ.get("JAXCABLE_NO_CACHE", "").strip() not in ("", "0"):
        return None
    if os.environ.get("JAXCABLE_CACHE_DIR"):
        return Path(os.environ["JAXCABLE_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache")
    return Path(base) / "jaxcable" / "xla"


#: glibc's ``M_TOP_PAD`` for the command line's process [bytes] (:func:`_tune_malloc`).
MALLOC_TOP_PAD = 64 << 20


def _tune_malloc() -> bool:
    r"""Let glibc's ``malloc`` grow (and keep, when it trims) its heaps by
    :data:`MALLOC_TOP_PAD` at a time instead of 128 KiB (``mallopt(M_TOP_PAD)``). XLA
    rebuilding a kept program from the compilation cache makes millions of small
    allocations; with the default pad a fifth of that time went to growing and trimming
    heaps (``mprotect``, page faults; ``perf``). Measured on this project's 2-core machine:
    the small study's rollout program loads in 1.28-1.33 s instead of 1.54 s, a warm small
    study takes 0.2-0.3 s less. The process keeps up to that much freed memory (of pages it
    used) per heap. Returns whether it was set (False off glibc: nothing changes)."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the process runs with
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    m_top_pad = -2  # <malloc.h>
    return mallopt(m_top_pad, MALLOC_TOP_PAD) == 1


def _configure(args: argparse.Namespace) -> None:
    r"""Configure JAX for the command line (module docstring), before JAX starts if it has
    not started yet (the host device count can only be set then); and the C library's
    allocator (:func:`_tune_malloc`)."""
    _tune_malloc()
    if "jax" not in sys.modules and not os.environ.get("JAX_PLATFORMS", "").startswith(
        ("gpu", "cuda")
    ):
        flags = os.environ.get("XLA_FLAGS", "")
        if "xla_force_host_platform_device_count" not in flags:
            n = max(1, min(os.cpu_count() or 1, 8))
            os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    import jax

    jax.config.update("jax_enable_x64", True)
    folder = None if getattr(args, "no_cache", False) else cache_dir()
    if folder is not None and jax.config.jax_compilation_cache_dir in (None, ""):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            writable = os.access(folder, os.W_OK)
        except OSError:
            writable = False
        if writable:
            jax.config.update("jax_compilation_cache_dir", str(folder))
            # Cache every program that takes noticeable time to compile (the rollout: ~10 s).
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        else:
            print(
                f"jaxcable: note: cannot write the cache folder {folder}; compiling without "
                "a cache (set JAXCABLE_CACHE_DIR)",
                file=sys.stderr,
            )


def _keeping_programs():
    r"""The command's traced programs kept beside the compilation cache (none without one):
    the acceleration limits' programs (a study's workspace test, the limits table), the
    tuner's derivative and the batch rollouts (the tuner's screens and verdicts) are loaded,
    not traced, by a later run (:mod:`jaxcable.xla`, :mod:`jaxcable.runs.programs`). For the
    command's duration only (an in-process :func:`main` leaves the library as it was)."""
    from jaxcable.runs.programs import store_for_cache
    from jaxcable.xla import keeping_programs

    return keeping_programs(store_for_cache())  # (None without a cache: no keeper)


def _progress(args) -> bool:
    if getattr(args, "progress", None) is not None:
        return bool(args.progress)
    return sys.stderr.isatty()


@contextlib.contextmanager
def _reading(what: str):
    """Turn the ValueErrors and TypeErrors of user input into one-line errors (anything
    raised while files and flags are read is about them; later ones are bugs)."""
    try:
        yield
    except JaxcableError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{what}: {err}") from None


def _check_image_path(path: str) -> None:
    from jaxcable.errors import InputError

    out = Path(path)
    ext = out.suffix.lower().lstrip(".")
    if ext not in _IMAGE_TYPES:
        raise InputError(
            f"--out {path}: unknown image type {out.suffix or '(none)'!r}",
            cli_fix=f"use one of {', '.join('.' + e for e in _IMAGE_TYPES[:4])}, ...",
        )
    if out.is_dir():
        raise InputError(f"--out {path}: is a folder", cli_fix="give a file name, e.g. map.png")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"--out {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"--out {path}: cannot write in {parent} (permission denied)")
            break


# --------------------------------------------------------------------------- commands


def _limits(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import numpy as np

    from jaxcable.errors import InputError
    from jaxcable.io.robot_file import load_robot
    from jaxcable.limits import accel_limits
    from jaxcable.model import paper_robot
    from jaxcable.model.robot import check_in_frame

    robot = load_robot(args.robot) if args.robot else paper_robot()
    m = robot.n_cables
    if not 0 <= args.broken <= m:
        parser.error(f"--broken: expected 0 (intact) or a cable number 1..{m}, got {args.broken}")
    if args.broken and m - 1 < 3:
        parser.error(
            f"--broken: this robot has {m} cables; with one broken fewer than 3 are "
            "left, and the limits need 3 (use --broken 0)"
        )
    if args.points < 2:
        parser.error(f"--points: expected at least 2, got {args.points}")
    if not np.isfinite(args.speed):
        parser.error(f"--speed: expected a finite speed [m/s], got {args.speed}")
    sp, start = np.asarray(args.sp), np.asarray(args.start)
    for flag, p, what in (("--sp", sp, "the safe pose"), ("--start", start, "the start")):
        try:
            check_in_frame(robot, p, flag, what)
        except InputError as err:
            parser.error(err.cli_message())
    if np.allclose(sp, start):
        parser.error("--start and --sp coincide: the direction towards the SP is undefined")
    broken = None if args.broken == 0 else args.broken - 1
    s = np.linspace(0.0, 1.0, args.points)[:, None]
    r = start + s * (sp - start)
    r[-1] = sp  # exactly the SP
    d = np.broadcast_to(sp - start, r.shape)
    v = args.speed * d / np.linalg.norm(sp - start)
    prev = accel_limits(robot, r, d, v, broken=broken, actuator=False)
    exact = accel_limits(robot, r, d, v, broken=broken, actuator=True)
    iterative = accel_limits(robot, r, d, v, broken=broken, method="iterative")
    dist = np.linalg.norm(r - sp, axis=1)
    label = "intact robot" if broken is None else f"cable {args.broken} broken"
    print(
        f"Acceleration limits towards SP = ({sp[0]:.3f}, {sp[1]:.3f}, {sp[2]:.3f}) m, {label}, "
        f"speed {args.speed:g} m/s towards the SP. Units: m, m/s^2; '-' = infeasible."
    )
    head = (
        f"{'dist':>6} {'x':>6} {'y':>6} {'z':>6} | {'no actuator':^17} | "
        f"{'actuator (exact)':^17} | {'paper iterative':^17}"
    )
    sub = f"{'':>27} | {'a_min':>8} {'a_max':>8} | {'a_min':>8} {'a_max':>8} | " + (
        f"{'a_min':>8} {'a_max':>8}"
    )
    print(head)
    print(sub)
    print("-" * len(head))

    def pair(lim, i) -> str:
        if not bool(lim.feasible[i]):
            return f"{'-':>8} {'-':>8}"
        return f"{float(lim.a_min[i]):8.3f} {float(lim.a_max[i]):8.3f}"

    for i in range(len(r)):
        print(
            f"{dist[i]:6.3f} {r[i, 0]:6.3f} {r[i, 1]:6.3f} {r[i, 2]:6.3f} | {pair(prev, i)} | "
            f"{pair(exact, i)} | {pair(iterative, i)}"
        )
    return 0


def _positive(parser, flag: str, value) -> None:
    if value is not None and value < 1:
        parser.error(f"{flag}: expected a positive integer, got {value}")


def _sweep(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import jax

    from jaxcable.io.store import check_output
    from jaxcable.io.sweep_file import load_sweep
    from jaxcable.maps.dataset import FORMAT as SWEEP_FORMAT
    from jaxcable.maps.engine import plan
    from jaxcable.runs import run_sweep

    _positive(parser, "--chunk-items", args.chunk_items)
    dask, shard = _where(args, parser)
    with _reading(args.config):
        loaded = load_sweep(args.config, args.overrides)  # errors before any work
    spec, chunk_items = loaded.spec, args.chunk_items or loaded.chunk_items
    check_output(args.out, overwrite=args.overwrite, expect=SWEEP_FORMAT)
    layout = plan(spec, chunk_items)
    devices = jax.local_devices()
    dims = dict(zip(spec.dims, spec.shape, strict=True))
    print(
        f"{spec.name}: {layout.n_items:,} limit pairs, dims {dims}, {layout.n_chunks} chunk(s), "
        f"{len(devices)} {devices[0].platform} device(s)",
        file=sys.stderr,
    )
    _RESUME["hint"] = f"finished chunks are kept in {args.out}; run the same command to resume"
    rep = run_sweep(
        spec,
        args.out,
        chunk_items=chunk_items,
        overwrite=args.overwrite,
        progress=_progress(args),
        dask=dask,
        shard=shard,
    )
    _report(args.out, rep, "limit pairs", "pairs/s")
    return 0


def _report(out, rep, items: str, rate: str) -> None:
    if rep.computed == 0:
        print(f"{out}: already complete ({rep.n_chunks} chunks); nothing to do")
        return
    resumed = f", {rep.skipped} already present (resumed)" if rep.skipped else ""
    repaired = f", {rep.repaired} recorded as done but missing (recomputed)" if rep.repaired else ""
    print(
        f"{out}: computed {rep.computed} chunk(s){resumed}{repaired}: {rep.items:,} {items} in "
        f"{rep.seconds:.2f} s ({rep.rate:,.{0 if rep.rate >= 10 else 2}f} {rate}, compilation "
        "and writing included)"
    )


def _survivability(out) -> None:
    """Print the study's clean share per broken cable (the robot's survivability), read with
    Zarr alone (no xarray: :func:`~jaxcable.report.comparison.survivability_of_store`)."""
    from jaxcable.report.comparison import survivability_markdown, survivability_of_store

    summary = survivability_of_store(out)
    pairs = any(isinstance(c, str) for rows in summary["variants"].values() for c in rows)
    what = "broken set" if pairs else "broken cable"
    table = survivability_markdown(summary)
    print(f"{out}: by {what} (95 % Wilson intervals)\n{table}", end="")


def _load_ahead(args: argparse.Namespace) -> None:
    """Start loading the rollout program the last run of this command used (in a background
    thread, while the study is read and its states checked; :meth:`ProgramStore.expect`)."""
    import hashlib

    from jaxcable.runs.programs import store_for_cache

    store = store_for_cache()
    if store is None:
        return
    try:
        text = hashlib.sha256(Path(args.config).read_bytes()).hexdigest()
    except OSError:
        return  # the file's error comes from load_study
    store.expect(
        "study",
        str(Path(args.config).resolve()),
        text,
        list(args.overrides),
        args.chunk_states,
        args.dtype,
    )


def _study(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import jax

    from jaxcable.io.store import check_output
    from jaxcable.io.study_file import load_study
    from jaxcable.runs import keep_trajectories, run_study
    from jaxcable.studies.engine import FORMAT as STUDY_FORMAT
    from jaxcable.studies.engine import study_layout
    from jaxcable.studies.spec import check_dtype

    _positive(parser, "--chunk-states", args.chunk_states)
    _positive(parser, "--decimate", args.decimate)
    if args.dtype is not None:
        check_dtype(args.dtype)  # refused before the file is read
    dask, shard = _where(args, parser)
    if dask is None:
        _load_ahead(args)
    with _reading(args.config):
        loaded = load_study(args.config, args.overrides)
    spec = loaded.spec
    if args.dtype is not None and args.dtype != spec.dtype:
        spec = dataclasses.replace(spec, dtype=args.dtype)
    keep = _indices(parser, args.keep_trajectories, spec.states.n)
    chunk = args.chunk_states or loaded.chunk_states
    check_output(args.out, overwrite=args.overwrite, expect=STUDY_FORMAT)
    layout = study_layout(spec, chunk)
    devices = jax.local_devices()
    n_out = int((~spec.states.in_workspace).sum())
    flagged = f" ({n_out} outside the nominal workspace, not simulated)" if n_out else ""
    print(
        f"{spec.name}: {spec.states.n:,} failure states{flagged} x {len(spec.planning)} planning "
        f"variant(s) {list(spec.planning)} = {layout.plan.n_items:,} rollouts in "
        f"{layout.plan.n_chunks} chunk(s), {len(devices)} {devices[0].platform} device(s), "
        f"{spec.dtype}",
        file=sys.stderr,
    )
    _RESUME["hint"] = f"finished chunks are kept in {args.out}; run the same command to resume"
    table = shard is None and len(spec.states.cables) > 1
    rep = run_study(
        spec,
        args.out,
        chunk_states=chunk,
        batch_states=loaded.batch_states,
        overwrite=args.overwrite,
        progress=_progress(args),
        dask=dask,
        shard=shard,
    )
    _report(args.out, rep, "rollouts", "rollouts/s")
    if table:
        _survivability(args.out)
    if keep and shard is None:
        keep_trajectories(spec, args.out, keep, args.decimate)
        print(
            f"{args.out}: time series of states {keep} (every {args.decimate}th step) in its "
            "group 'trajectories'",
            file=sys.stderr,
        )
    return 0


def _tune(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import json

    from jaxcable.io.design_file import load_tune
    from jaxcable.io.design_runs import check_run_dir, run_tune
    from jaxcable.report import stats
    from jaxcable.report.stats import format_diff, format_share

    if args.screen is not None and args.screen < 0:
        parser.error(f"--screen: expected an integer >= 0 (0: no screen), got {args.screen}")
    overrides = list(args.overrides)
    if args.screen is not None:
        overrides.append(f"screen.count={args.screen}")
    with _reading(args.config):
        spec = load_tune(args.config, overrides)
    check_run_dir(args.out, "tune", spec.text, overwrite=args.overwrite)
    _RESUME["hint"] = f"every iterate is kept in {args.out}; run the same command to resume"

    def say(msg):  # one line per stage and iterate, unless --no-progress
        if args.progress is not False:
            print(msg, file=sys.stderr, flush=True)

    result = run_tune(spec, args.out, overwrite=args.overwrite, progress=say)
    paired = result["held_out"]["paired"]
    n = paired["states"]

    def verdict(label):
        h = paired[label]
        return (
            f"  {label + ':':8s} clean {format_share(h['clean'], n)}, recovery time p50 "
            f"{h['recovery_time_p50_s']:.3f} s / p95 {h['recovery_time_p95_s']:.3f} s"
        )

    gained, lost = paired["not_to_clean"]["count"], paired["clean_to_not"]["count"]
    diff = stats.PairedDifference(
        paired["difference"],
        *paired["difference_ci95"],
        n,
        gained,
        lost,
        paired["both_clean"],
        paired["neither_clean"],
    )
    print(json.dumps({k: result[k] for k in ("params_initial", "params_final")}))
    lines = [
        f"{spec.name}: objective {result['objective_initial']:.6g} -> "
        f"{result['objective_final']:.6g}, chosen by the {result['chosen']['by']} "
        f"({result['optimizer']['message']})",
        f"{spec.name}: held-out verdict, the same {n} states for both designs:",
        verdict("initial"),
        verdict("final"),
        f"  final - initial: {format_diff(diff)}; {gained} states not -> clean, {lost} "
        f"clean -> not; {args.out}/result.json",
    ]
    for cable, pc in (result["held_out"].get("per_cable") or {}).items():
        k = pc["states"]
        d = stats.PairedDifference(
            pc["difference"],
            *pc["difference_ci95"],
            k,
            pc["not_to_clean"]["count"],
            pc["clean_to_not"]["count"],
            pc["both_clean"],
            pc["neither_clean"],
        )
        lines.append(
            f"  cable {cable}: {format_share(pc['initial']['clean'], k)} -> "
            f"{format_share(pc['final']['clean'], k)}, {format_diff(d)}"
        )
    if "size_cost" in result["held_out"]:  # the verdict counts the actuators' size
        size, score = result["held_out"]["size_cost"], result["held_out"]["score"]
        lines.append(
            f"  size cost {100 * size['initial']:.1f} -> {100 * size['final']:.1f} points; "
            f"clean share less size {100 * score['initial']:.1f} -> {100 * score['final']:.1f}"
        )
    print("\n".join(lines), file=sys.stderr)
    return 0


def _sensitivity(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from jaxcable.io.design_file import load_sensitivity
    from jaxcable.io.design_runs import check_run_dir, run_sensitivity, sensitivity_markdown
    from jaxcable.report.plots import plot_tornado

    with _reading(args.config):
        sf = load_sensitivity(args.config, args.overrides)
    check_run_dir(args.out, "sensitivity", sf.study.text, overwrite=args.overwrite)

    def say(msg):
        if _progress(args):
            print(msg, file=sys.stderr, flush=True)

    sens = run_sensitivity(sf, args.out, overwrite=args.overwrite, progress=say)
    plot_tornado(sens).savefig(Path(args.out) / "tornado.png", dpi=120)
    print(sensitivity_markdown(sens, top=5))
    bad = int((~sens.agree).sum())
    print(
        f"{sf.study.name}: {len(sens.params)} parameters x {len(sens.metrics)} metrics; "
        f"{bad} elasticit{'y' if bad == 1 else 'ies'} disagree with the finite difference; "
        f"{args.out}/sensitivity.csv, tornado.png",
        file=sys.stderr,
    )
    return 0


def _indices(parser, text: str, n: int) -> list[int]:
    if not text.strip():
        return []
    try:
        idx = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        parser.error(f"--keep-trajectories {text!r}: expected state indices, e.g. 0,5,17")
    bad = [i for i in idx if not 0 <= i < n]
    if bad:
        parser.error(f"--keep-trajectories: states {bad} do not exist (0..{n - 1})")
    return sorted(set(idx))


def _pairs(items: list[str], flag: str, parser) -> dict:
    import math

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            parser.error(f"{flag} {item!r}: expected NAME=VALUE")
        if value.lower() in ("true", "false"):
            out[name] = value.lower() == "true"
            continue
        try:
            out[name] = float(value)
        except ValueError:
            out[name] = value  # a label (a planning variant)
            continue
        if not math.isfinite(out[name]):
            parser.error(f"{flag} {item!r}: VALUE must be finite")
    return out


def _plot(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from jaxcable.io.store import open_result, store_format
    from jaxcable.report.plots import dataset_kind, plot_dataset

    if args.dpi < 1:
        parser.error(f"--dpi: expected a positive resolution, got {args.dpi}")
    sel = _pairs(args.sel, "--sel", parser)
    _check_image_path(args.out)
    fmt = store_format(args.store)
    if fmt is None:
        from jaxcable.errors import StoreError

        raise StoreError(
            f"{args.store}: not a jaxcable store",
            cli_fix="give a store written by `jaxcable sweep`, `study` or `simulate --out`",
        )
    ds = open_result(args.store, fmt, fmt.split("-")[1].split("/")[0])
    if dataset_kind(ds) == "study":
        from jaxcable.io.store import decode_planning

        ds = decode_planning(ds)
    fig = plot_dataset(ds, args.var, sel=sel)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=args.dpi)
    print(f"{args.out}: drawn from {args.store}")
    return 0


def _simulate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import json
    import time

    import jax

    from jaxcable.io.case_file import load_case
    from jaxcable.io.store import check_output, write_dataset
    from jaxcable.recovery.dataset import summary_dict, trajectory_dataset
    from jaxcable.recovery.rollout import simulate

    with _reading(args.config):
        loaded = load_case(args.config, args.overrides)
    robot, case, settings, info = loaded.robot, loaded.case, loaded.settings, loaded.info
    out = Path(args.out) if args.out else None
    if out is not None:
        check_output(out, overwrite=args.overwrite)  # before any work
    progress = _progress(args)
    t0 = time.perf_counter()
    if progress:
        print(
            f"{loaded.name}: compiling and rolling out {settings.steps} control steps ...",
            file=sys.stderr,
            flush=True,
        )
    traj, summary = simulate(robot, case, settings)
    summary = jax.block_until_ready(summary)
    seconds = time.perf_counter() - t0
    result = summary_dict(summary)
    if args.summary_json:
        print(json.dumps(result))
    else:
        second = ""
        if loaded.second_cable:
            second = (
                f"cable {loaded.second_cable} at {float(case.t_fail2):g} s, then safe pose "
                f"{[round(float(x), 4) for x in case.sp2]} m; "
            )
        print(
            f"{loaded.name}: cable {loaded.broken_cable} fails at {float(case.t_fail):g} s; "
            f"safe pose {[round(float(x), 4) for x in case.sp]} m ({loaded.sp_source}); "
            f"{second}{settings.steps} control steps in {seconds:.2f} s (compilation included)"
        )
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"  {key:<{width}}  {value}")
    if out is not None:
        ds = trajectory_dataset(robot, traj, summary, {**info, "t_fail": float(case.t_fail)}, case)
        write_dataset(ds, out, overwrite=args.overwrite)
        print(f"{out}: time series written", file=sys.stderr)
    if not result["reached_sp"]:
        print(
            f"jaxcable: the strategy did not reach the safe pose (exit {EXIT_NOT_REACHED})",
            file=sys.stderr,
        )
        return EXIT_NOT_REACHED
    return 0


def _figures(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from jaxcable.examples import folder
    from jaxcable.report.figures import make_figures

    sweeps = Path(args.sweeps) if args.sweeps else Path("sweeps")
    if args.sweeps is None and not (sweeps / "fig5_fig6.toml").is_file():
        sweeps = folder()  # outside the repository: the installed examples
    if not sweeps.is_dir():
        parser.error(f"--sweeps {sweeps}: no such folder")
    readme = args.readme or None
    if readme and not Path(readme).is_file():
        if args.readme != "README.md":
            parser.error(f"--readme {readme}: no such file")
        print(
            f"jaxcable: note: no {readme} here; the comparison blocks are printed only",
            file=sys.stderr,
        )
        readme = None
    progress = _progress(args) or True  # a long job: say what it does (stderr)

    def log(msg: str) -> None:
        if progress:
            print(msg, file=sys.stderr, flush=True)

    blocks = make_figures(
        sweeps,
        args.out_dir,
        work=args.work,
        readme=readme,
        log=log,
        study_store=args.study,
        survivability_store=args.survivability,
        survivability_double_store=args.survivability_double,
    )
    for block in blocks:
        print(block)
    return 0


def _info(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import platform
    from importlib import metadata

    import jax

    print(f"jaxcable {_version()}")
    print(f"python {platform.python_version()} ({platform.platform()})")
    for pkg in ("jax", "jaxlib", "numpy", "xarray", "zarr", "matplotlib", "jaxopt", "tqdm"):
        try:
            print(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            print(f"{pkg} not installed")
    devices = jax.devices()
    print(f"backend {jax.default_backend()}: {len(devices)} device(s) {devices}")
    print(f"float64 (jax_enable_x64) {jax.config.jax_enable_x64}")
    folder = jax.config.jax_compilation_cache_dir
    if folder:
        size = sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())
        print(f"compilation cache {folder} ({size / 1e6:.1f} MB)")
    else:
        print("compilation cache off")
    print(f"XLA_FLAGS {os.environ.get('XLA_FLAGS', '')!r}")
    from jaxcable.examples import folder as examples

    print(f"example files {examples()}")
    return 0


def _example(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from jaxcable import examples

    if not args.name:
        print(f"example files (in {examples.folder()}); `jaxcable example NAME` copies one:")
        for name in examples.names():
            print(f"  {name}")
        return 0
    try:
        examples.path(args.name)
    except KeyError:
        parser.error(f"NAME {args.name!r}: no such example; `jaxcable example` lists them")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: is a file, not a folder")
    try:
        written = examples.copy(out, args.name)
    except FileExistsError as err:
        raise ConfigError(f"--out {out}: {err}") from None
    for path in written:
        print(f"{path}: written")
    if not written:
        print(f"{out}: already holds {args.name} (unchanged)")
    return 0


COMMANDS = {
    "limits": _limits,
    "sweep": _sweep,
    "study": _study,
    "tune": _tune,
    "sensitivity": _sensitivity,
    "plot": _plot,
    "simulate": _simulate,
    "figures": _figures,
    "info": _info,
    "example": _example,
}


def main(argv: Sequence[str] | None = None) -> int:
    """The command line, called in-process (``argv`` or ``sys.argv[1:]``): returns the exit
    code; the signal handlers are restored on the way out."""
    return _main(argv, restore=True)


def run() -> None:
    r"""The ``jaxcable`` executable and ``python -m jaxcable.cli``: :func:`main`, then the
    process's exit with its code.

    Once the command is over, Ctrl-C and SIGTERM are ignored rather than restored: Python's
    teardown (and XLA's, 0.1-0.5 s after the last line of output) resets its handlers to the
    system's default, and a signal then killed the process without a message (exit -2), the
    work done and written. Ignored, the exit code is the command's.

    The process then ends at once (``os._exit``), without Python's and XLA's teardown: every
    result is written by then (each chunk's writes are awaited before it is recorded done, the
    kept programs and compiled executables are written when made) and the output is flushed
    here; the teardown freed the compiled programs one by one, ~0.7 s of a warm small study's
    ~9 s. A program still loading ahead (:meth:`ProgramStore.expect`) is abandoned."""
    code = _main(None, restore=False)
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing left to show
            pass
    os._exit(0 if code is None else int(code))


def _main(argv: Sequence[str] | None, *, restore: bool) -> int:
    # Ctrl-C (KeyboardInterrupt) and SIGTERM end the same way at any moment: start-up,
    # compilation, computation, writing.
    handled = (signal.SIGINT,) + ((signal.SIGTERM,) if sys.platform != "win32" else ())
    previous = {sig: signal.signal(sig, _on_signal) for sig in handled}
    _RESUME["hint"] = None
    try:
        parser = _parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_usage(sys.stderr)
            print(
                "jaxcable: error: a command is required (jaxcable --help lists them)",
                file=sys.stderr,
            )
            return EXIT_USER_ERROR
        if args.command == "example":
            return COMMANDS[args.command](args, parser)
        _configure(args)
        with _keeping_programs():
            return COMMANDS[args.command](args, parser)
    except JaxcableError as err:
        print(f"jaxcable: error: {err.cli_message()}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as err:
        # A file the user named (unreadable, a folder where a file is needed, a full disk).
        where = f"{err.filename}: " if err.filename else ""
        print(f"jaxcable: error: {where}{err.strerror or err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:  # raised by a handler installed over ours
        _exit_interrupted()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if restore else signal.SIG_IGN)
    return EXIT_INTERRUPTED  # not reached


if __name__ == "__main__":
    run()
