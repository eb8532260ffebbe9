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

from jaxcable.config import ConfigError
from jaxcable.store import StoreError

PAPER_SP = (0.55, 0.6, 0.3)
PAPER_FAILURE_POINT = (1.85, 0.55, 0.3)


def _version() -> str:
    from jaxcable import __version__

    return __version__


def _add_set(parser: argparse.ArgumentParser, kind: str, example: str) -> None:
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
        help=f"override a {kind}-file value (TOML syntax), e.g. --set {example}; repeatable",
    )  # fmt: skip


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
        "--chunk-items", type=int, default=None, metavar="N",
        help="limit pairs per chunk (bounds memory; default from the file or 1048576)",
    )  # fmt: skip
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
        "--var", default="a_max", choices=("a_max", "a_min", "both"),
        help="maps: which limit to draw (default a_max, Fig. 5; a_min is Fig. 6)",
    )  # fmt: skip
    pl.add_argument(
        "--sel", action="append", default=[], metavar="NAME=VALUE",
        help="pick one value of an extra dimension (e.g. --sel rho=0.03); repeatable",
    )  # fmt: skip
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
        "--work", default=None, metavar="DIR",
        help="keep the stores here (default: a temporary directory, removed afterwards)",
    )  # fmt: skip
    fg.add_argument(
        "--readme", default="README.md", metavar="FILE",
        help="README whose paper-comparison block is rewritten ('' to skip)",
    )  # fmt: skip
    return parser


def _x64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)


def _sweep(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    _x64()  # before the robot is built: its leaves take the default float dtype
    import jax

    from jaxcable.config import load_sweep

    spec, chunk_items = load_sweep(args.config, args.overrides)  # errors before any work
    if args.chunk_items is not None:
        if args.chunk_items < 1:
            parser.error(f"--chunk-items: expected a positive integer, got {args.chunk_items}")
        chunk_items = args.chunk_items

    from jaxcable.store import run_sweep
    from jaxcable.sweep import plan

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
            spec, args.out, chunk_items=chunk_items, overwrite=args.overwrite,
            progress=not args.no_progress,
        )  # fmt: skip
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

    from jaxcable.plots import plot_dataset
    from jaxcable.store import open_sweep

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

    from jaxcable.config import load_case
    from jaxcable.simulate import simulate
    from jaxcable.store import summary_dict, trajectory_dataset

    robot, case, settings, info = load_case(args.config, args.overrides)
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not args.overwrite:
        raise StoreError(f"{out}: exists; choose another --out or pass --overwrite")
    t0 = time.perf_counter()
    traj, summary = jax.jit(simulate)(robot, case, settings)
    summary = jax.block_until_ready(summary)
    seconds = time.perf_counter() - t0
    result = summary_dict(summary)
    if args.summary_json:
        print(json.dumps(result))
    else:
        print(f"{info['name']}: cable {info['broken_cable']} fails at {float(case.t_fail):g} s; "
              f"safe pose {[round(float(x), 4) for x in case.sp]} m ({info['sp_source']}); "
              f"{settings.steps} control steps in {seconds:.2f} s "
              "(compilation included)")  # fmt: skip
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"  {key:<{width}}  {value}")
    if out is not None:
        if out.exists():
            shutil.rmtree(out)
        trajectory_dataset(robot, traj, summary, info).to_zarr(out, mode="w", consolidated=False)
        print(f"{out}: time series written", file=sys.stderr)
    return 0


_BEGIN = "<!-- paper-comparison:begin (generated by `jaxcable figures`; do not edit) -->"
_END = "<!-- paper-comparison:end -->"


_RBEGIN = "<!-- recovery-comparison:begin (generated by `jaxcable figures`; do not edit) -->"
_REND = "<!-- recovery-comparison:end -->"


def replace_block(text: str, block: str, begin: str = _BEGIN, end: str = _END) -> str:
    """``text`` with the generated block between the ``begin`` and ``end`` markers replaced."""
    if begin not in text or end not in text:
        raise ConfigError(f"README: markers {begin!r} and {end!r} not found")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{block}{end}{tail}"


#: The failure cases of the recovery figures: README name -> case file in sweeps/.
RECOVERY_CASES = {
    "paper_case": "paper_case",
    "cmin_1.1": "paper_case_cmin_1.1",
    "cmin_1.4": "paper_case_cmin_1.4",
    "taumax_32": "paper_case_taumax_32",
    "taumax_37": "paper_case_taumax_37",
}


def recovery_results(sweeps):
    """Run the recovery cases and Fig. 8; returns ``(runs, fig8)`` for the figures and the
    README (``runs``: name -> (summary dict, dataset))."""
    from pathlib import Path

    import jax
    import jax.numpy as jnp

    from jaxcable.comparison import FIG8
    from jaxcable.config import load_case
    from jaxcable.simulate import Settings, line_rollout, simulate
    from jaxcable.store import summary_dict, trajectory_dataset

    sim = jax.jit(simulate)
    runs = {}
    for name, file in RECOVERY_CASES.items():
        robot, case, settings, info = load_case(Path(sweeps) / f"{file}.toml")
        info["t_fail"] = float(case.t_fail)
        traj, summary = sim(robot, case, settings)
        runs[name] = (summary_dict(summary), trajectory_dataset(robot, traj, summary, info))
        if name == "paper_case":
            paper = (robot, case)
    robot, case = paper
    e = case.r_fail - case.sp
    e = e / jnp.linalg.norm(e)
    roll = jax.jit(line_rollout, static_argnames="settings")
    fig8 = {
        d: roll(
            robot, case.sp + d * e, -0.64 * e, case.sp, case.broken, settings=Settings(duration=3.0)
        )
        for d in FIG8
    }
    return runs, fig8


def _figures(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import tempfile
    from pathlib import Path

    _x64()
    from jaxcable.config import load_sweep

    sweeps = Path(args.sweeps)
    specs = {n: load_sweep(sweeps / f"{n}.toml") for n in ("fig5_fig6", "fig7", "fig5_margin")}
    from jaxcable import comparison
    from jaxcable.plots import plot_lines, plot_maps
    from jaxcable.store import open_sweep, run_sweep

    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        ds = {}
        for name, (spec, chunk_items) in specs.items():
            store = work / f"{name}.zarr"
            rep = run_sweep(spec, store, chunk_items=chunk_items, progress=False)
            print(f"{store}: {rep.items:,} pairs in {rep.seconds:.2f} s", file=sys.stderr)
            ds[name] = open_sweep(store).load()
        for path, fig in (
            (out_dir / "fig5_max_accel.png", plot_maps(ds["fig5_fig6"], "a_max")),
            (out_dir / "fig6_min_accel.png", plot_maps(ds["fig5_fig6"], "a_min")),
            (out_dir / "fig7_lines.png", plot_lines(ds["fig7"])),
        ):
            fig.savefig(path, dpi=120)
            print(f"{path}: written")
        block = comparison.comparison_markdown(
            comparison.map_summary(ds["fig5_fig6"]),
            comparison.margin_summary(ds["fig5_margin"]),
            comparison.lines_summary(ds["fig7"]),
        )
    print(block)
    recovery = _recovery_figures(sweeps, out_dir)
    print(recovery)
    if args.readme:
        readme = Path(args.readme)
        text = replace_block(readme.read_text(), block)
        readme.write_text(replace_block(text, recovery, _RBEGIN, _REND))
        print(f"{readme}: paper comparisons updated")
    return 0


def _recovery_figures(sweeps, out_dir) -> str:
    """Figs. 8-15 into ``out_dir``; returns the README's recovery comparison block."""
    from jaxcable import comparison, plots
    from jaxcable.config import load_robot
    from jaxcable.workspace import slice_mask

    runs, fig8 = recovery_results(sweeps)
    ds = runs["paper_case"][1]
    robot = load_robot(sweeps / "robots" / "paper.toml")
    z_sp = float(ds["r"].values[-1, 2])
    boundary = slice_mask(robot, z_sp, int(ds.attrs["case_broken_cable"]) - 1, n=241,
                          bounded=True)  # fmt: skip
    t32, t37 = runs["taumax_32"][1], runs["taumax_37"][1]
    c11, c14 = runs["cmin_1.1"][1], runs["cmin_1.4"][1]
    figures = {
        "fig8_motion_laws.png": plots.plot_motion_laws(fig8),
        "fig9_xy.png": plots.plot_xy(ds, boundary),
        "fig10_3d.png": plots.plot_3d(ds),
        "fig11_coordinates.png": plots.plot_series(ds, "r", "Fig. 11: end-effector coordinates "
                                                   "(dashed: phase changes)"),  # fmt: skip
        "fig12_tensions.png": plots.plot_series(ds, "tension", "Fig. 12: cable tensions"),
        "fig13_torques.png": plots.plot_series(ds, "torque", "Fig. 13: motor torques"),
        "fig14_taumax.png": plots.plot_pair(t32, t37, "tension", ("(a) tau_max = 32 N",
                                            "(b) tau_max = 37 N"), "Fig. 14: cable tensions"),
        "fig15_cmin.png": plots.plot_pair(c11, c14, "torque", ("(a) c_min = -1.1 N m",
                                          "(b) c_min = -1.4 N m"), "Fig. 15: motor torques"),
    }  # fmt: skip
    for name, fig in figures.items():
        fig.savefig(out_dir / name, dpi=110)
        print(f"{out_dir / name}: written")
    return comparison.recovery_markdown(runs, fig8)


def _limits(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    _x64()
    import numpy as np

    import jaxcable as jc

    robot = jc.load_robot(args.robot) if args.robot else jc.paper_robot()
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
    prev = jc.accel_limits(robot, r, d, v, broken=broken, actuator=False)
    exact = jc.accel_limits(robot, r, d, v, broken=broken, actuator=True)
    iterative = jc.accel_limits(robot, r, d, v, broken=broken, method="iterative")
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
    from jaxcable.plots import PlotError

    commands = {"limits": _limits, "sweep": _sweep, "plot": _plot, "figures": _figures,
                "simulate": _simulate}  # fmt: skip
    try:
        if args.command in commands:
            return commands[args.command](args, parser)
    except (ConfigError, StoreError, PlotError) as err:
        print(f"jaxcable: error: {err}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
