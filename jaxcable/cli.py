r"""The ``jaxcable`` command line (the edge: it reads files and sets float64).

Subcommands:

* ``jaxcable limits``: acceleration limits along a straight line towards a safe pose, with and
  without actuator dynamics and by the paper's iterative method, printed as a table.
* ``jaxcable sweep CONFIG --out STORE``: a sweep file (``docs/sweeps.md``) into a resumable
  Zarr store, chunk by chunk with a progress bar.
* ``jaxcable plot STORE --out FILE.png``: heat maps (Figs. 5-6) or lines (Fig. 7) of a store.
* ``jaxcable simulate CASE``: the recovery strategy end to end for a failure case (summary,
  time series).
* ``jaxcable figures``: regenerate ``figures/*.png`` and the README's paper comparison.

User-facing cable numbers are 1-based as in the paper ("cable 3"); the library is 0-based.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from jaxcable.errors import JaxcableError

PAPER_SP = (0.55, 0.6, 0.3)
PAPER_FAILURE_POINT = (1.85, 0.55, 0.3)


def _version() -> str:
    from jaxcable._version import __version__

    return __version__


def _add_set(parser: argparse.ArgumentParser, kind: str, example: str) -> None:
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help=f"override a {kind}-file value (TOML syntax), e.g. --set {example}; repeatable",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxcable",
        description="Differentiable batch analysis of cable robots after a cable failure.",
    )
    parser.add_argument("--version", action="version", version=f"jaxcable {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    lim = sub.add_parser(
        "limits",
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
    lim.add_argument(
        "--speed", type=float, default=0.0, help="speed towards the SP [m/s] (default 0)"
    )

    sw = sub.add_parser(
        "sweep",
        help="evaluate a sweep file into a resumable Zarr store",
        description=(
            "Evaluate the acceleration limits of a sweep file (docs/sweeps.md) into an xarray "
            "Zarr store, chunk by chunk. Interrupted, the same command resumes at the first "
            "missing chunk; a store of a different sweep is never overwritten silently."
        ),
    )
    sw.add_argument("config", metavar="CONFIG", help="sweep TOML file (see sweeps/)")
    sw.add_argument("--out", required=True, metavar="STORE", help="output Zarr store (directory)")
    _add_set(sw, "sweep", "grid.x.num=2401")
    sw.add_argument(
        "--chunk-items",
        type=int,
        default=None,
        metavar="N",
        help="limit pairs per chunk (bounds memory; default from the file or 1048576)",
    )
    sw.add_argument("--overwrite", action="store_true", help="replace a store of another sweep")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")

    pl = sub.add_parser(
        "plot",
        help="draw a sweep store (maps or lines) into an image",
        description=(
            "Heat maps in the style of Figs. 5-6 (grid sweeps) or lines in the style of Fig. 7 "
            "(lines sweeps). Dimensions other than x, y (or direction, distance) and actuator "
            "need one value each: --sel NAME=VALUE (nearest coordinate)."
        ),
    )
    pl.add_argument("store", metavar="STORE", help="Zarr store written by `jaxcable sweep`")
    pl.add_argument("--out", required=True, metavar="FILE", help="image file (.png, .pdf, .svg)")
    pl.add_argument(
        "--var",
        default="a_max",
        choices=("a_max", "a_min", "both"),
        help="maps: which limit to draw (default a_max, Fig. 5; a_min is Fig. 6)",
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
        help="simulate the recovery after a cable failure (summary, time series)",
        description=(
            "Closed-loop simulation of robot, actuators and recovery strategy for a failure "
            "case file (docs/recovery.md): nominal motion, failure, connecting path, straight "
            "line to the safe pose, hold."
        ),
    )
    sm.add_argument(
        "config", metavar="CASE", help="failure-case TOML (e.g. sweeps/paper_case.toml)"
    )
    sm.add_argument("--out", metavar="STORE", help="write the time series (xarray Zarr store)")
    sm.add_argument("--summary-json", action="store_true", help="print the summary as one JSON")
    _add_set(sm, "case", "robot.c_min=-1.4")
    sm.add_argument("--overwrite", action="store_true", help="replace an existing --out store")

    fg = sub.add_parser(
        "figures",
        help="regenerate figures/*.png and the README's paper comparison",
        description=(
            "Run sweeps/fig5_fig6.toml, sweeps/fig7.toml and sweeps/fig5_margin.toml, draw "
            "figures/fig5_max_accel.png, fig6_min_accel.png and fig7_lines.png, and rewrite "
            "the paper-comparison block of README.md from the stores."
        ),
    )
    fg.add_argument("--sweeps", default="sweeps", metavar="DIR", help="sweep files (sweeps/)")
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
        help="README whose paper-comparison block is rewritten ('' to skip)",
    )
    return parser


def _x64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)


def _sweep(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    _x64()  # before the robot is built: its leaves take the default float dtype
    import jax

    from jaxcable.io.sweep_file import load_sweep

    loaded = load_sweep(args.config, args.overrides)  # errors before any work
    spec, chunk_items = loaded.spec, loaded.chunk_items
    if args.chunk_items is not None:
        if args.chunk_items < 1:
            parser.error(f"--chunk-items: expected a positive integer, got {args.chunk_items}")
        chunk_items = args.chunk_items

    from jaxcable.io.store import run_sweep
    from jaxcable.maps.engine import plan

    layout = plan(spec, chunk_items)
    devices = jax.local_devices()
    dims = dict(zip(spec.dims, spec.shape, strict=True))
    print(
        f"{spec.name}: {layout.n_items:,} limit pairs, dims {dims}, "
        f"{layout.n_chunks} chunk(s), {len(devices)} {devices[0].platform} device(s)",
        file=sys.stderr,
    )
    try:
        rep = run_sweep(
            spec,
            args.out,
            chunk_items=chunk_items,
            overwrite=args.overwrite,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        print(
            f"jaxcable: interrupted; completed chunks are kept in {args.out}. Run the same "
            "command again to resume.",
            file=sys.stderr,
        )
        return 130
    if rep.computed == 0:
        print(f"{args.out}: already complete ({rep.n_chunks} chunks); nothing to do")
    else:
        resumed = f", {rep.skipped} already present (resumed)" if rep.skipped else ""
        print(
            f"{args.out}: computed {rep.computed} chunk(s){resumed}: {rep.items:,} limit pairs "
            f"in {rep.seconds:.2f} s ({rep.rate:,.0f} pairs/s, compilation and writing included)"
        )
    return 0


def _pairs(items: list[str], flag: str, parser) -> dict:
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
            parser.error(f"{flag} {item!r}: VALUE must be a number or true/false")
    return out


def _plot(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from pathlib import Path

    from jaxcable.io.store import open_sweep
    from jaxcable.report.plots import plot_dataset

    sel = _pairs(args.sel, "--sel", parser)
    ds = open_sweep(args.store)
    fig = plot_dataset(ds, args.var, sel=sel)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=args.dpi)
    print(f"{args.out}: drawn from {args.store}")
    return 0


def _simulate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import json
    import shutil
    import time
    from pathlib import Path

    _x64()
    import jax

    from jaxcable.errors import StoreError
    from jaxcable.io.case_file import load_case
    from jaxcable.recovery.dataset import summary_dict, trajectory_dataset
    from jaxcable.recovery.rollout import simulate

    loaded = load_case(args.config, args.overrides)
    robot, case, settings, info = loaded.robot, loaded.case, loaded.settings, loaded.info
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not args.overwrite:
        raise StoreError(f"{out}: exists", cli_fix="choose another --out or pass --overwrite")
    t0 = time.perf_counter()
    traj, summary = simulate(robot, case, settings)
    summary = jax.block_until_ready(summary)
    seconds = time.perf_counter() - t0
    result = summary_dict(summary)
    if args.summary_json:
        print(json.dumps(result))
    else:
        print(
            f"{info['name']}: cable {info['broken_cable']} fails at {float(case.t_fail):g} s; "
            f"safe pose {[round(float(x), 4) for x in case.sp]} m ({info['sp_source']}); "
            f"{settings.steps} control steps in {seconds:.2f} s "
            "(compilation included)"
        )
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"  {key:<{width}}  {value}")
    if out is not None:
        if out.exists():
            shutil.rmtree(out)
        trajectory_dataset(robot, traj, summary, info).to_zarr(out, mode="w", consolidated=False)
        print(f"{out}: time series written", file=sys.stderr)
    return 0


def _figures(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    _x64()
    from jaxcable.report.figures import make_figures

    block, recovery = make_figures(
        args.sweeps, args.out_dir, work=args.work, readme=args.readme or None
    )
    print(block)
    print(recovery)
    return 0


def _limits(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    _x64()
    import numpy as np

    from jaxcable.io.robot_file import load_robot
    from jaxcable.limits import accel_limits
    from jaxcable.model import paper_robot

    robot = load_robot(args.robot) if args.robot else paper_robot()
    m = robot.n_cables
    if not 0 <= args.broken <= m:
        parser.error(f"--broken: expected 0 (intact) or a cable number 1..{m}, got {args.broken}")
    if args.points < 2:
        parser.error(f"--points: expected at least 2, got {args.points}")
    broken = None if args.broken == 0 else args.broken - 1
    sp = np.asarray(args.sp)
    start = np.asarray(args.start)
    if np.allclose(sp, start):
        parser.error("--start and --sp coincide: the direction towards the SP is undefined")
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    commands = {
        "limits": _limits,
        "sweep": _sweep,
        "plot": _plot,
        "figures": _figures,
        "simulate": _simulate,
    }
    try:
        if args.command in commands:
            return commands[args.command](args, parser)
    except JaxcableError as err:
        print(f"jaxcable: error: {err.cli_message()}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
