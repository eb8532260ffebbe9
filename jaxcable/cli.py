r"""The ``jaxcable`` command line (the edge: it reads files and sets float64).

Subcommands:

* ``jaxcable limits``: acceleration limits along a straight line towards a safe pose, with and
  without actuator dynamics and by the paper's iterative method, printed as a table.

User-facing cable numbers are 1-based as in the paper ("cable 3"); the library is 0-based.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from jaxcable.config import ConfigError

PAPER_SP = (0.55, 0.6, 0.3)
PAPER_FAILURE_POINT = (1.85, 0.55, 0.3)


def _version() -> str:
    from jaxcable import __version__

    return __version__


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
    return parser


def _limits(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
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
    try:
        if args.command == "limits":
            return _limits(args, parser)
    except ConfigError as err:
        print(f"jaxcable: error: {err}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
