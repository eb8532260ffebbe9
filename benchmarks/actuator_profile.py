r"""Benchmark: the clean share of the actuator design space, with and without a motor speed
limit (issue 15, item 5: does the drum radius have an interior optimum?)

Rolls out the training states of ``sweeps/tune_actuator.toml`` (or ``--config``) for every
drum radius of ``--rho`` and every symmetric torque limit ``c_max = -c_min`` of ``--torque``,
once with the file's no-load speed ``omega_0`` and once with none (``omega_0 = inf``, the
paper's motors), and prints the clean share per point (a Markdown table per ``omega_0``, and
the clean share less the file's size cost). A smaller drum gives more cable force per N m;
with a speed limit it also turns the motor faster, where the motor has less torque.

    .venv/bin/python benchmarks/actuator_profile.py
    .venv/bin/python benchmarks/actuator_profile.py --rho 0.02 0.04 0.08 --torque 2 --json p.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "sweeps" / "tune_actuator.toml"))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--rho", type=float, nargs="+", default=[0.02, 0.025, 0.03, 0.035, 0.04, 0.05, 0.06, 0.08]
    )
    p.add_argument("--torque", type=float, nargs="+", default=[1.0, 2.0, 3.0, 4.0])
    p.add_argument("--json", default=None)
    args = p.parse_args()
    jax.config.update("jax_enable_x64", True)
    from jaxcable.design.tune import size_of, verdict_metrics, verdicts
    from jaxcable.io.design_file import load_tune

    spec = load_tune(args.config, args.overrides)
    names = list(spec.space.names)
    if names != ["robot.rho", "robot.c_max", "robot.c_min"]:
        raise SystemExit(f"{args.config}: expected the variables rho, c_max, c_min, got {names}")
    omega = float(np.asarray(spec.training.robot.omega_0).max())
    xs = np.array([[r, c, -c] for c in args.torque for r in args.rho])
    out = {"config": args.config, "overrides": args.overrides, "rows": []}
    for w in (omega, float("inf")):
        s = load_tune(args.config, [*args.overrides, f"robot.omega_0={w}"])
        t0 = time.perf_counter()
        vs = verdicts(s, xs, chunk_states=s.chunk_states)
        sec = time.perf_counter() - t0
        shares = np.array([verdict_metrics(v)["clean_share"] for v in vs])
        sizes = np.array([size_of(s, x) for x in xs])
        n = int(np.asarray(s.training.states.in_workspace).sum())
        print(
            f"\nomega_0 = {w:g} rad/s: clean share of {n} training states "
            f"(and less the size cost {s.size_torque:g} per N m of range), {sec:.0f} s\n"
        )
        print("| c_max = -c_min [N m] | " + " | ".join(f"rho {r:g}" for r in args.rho) + " |")
        print("|---|" + "---|" * len(args.rho))
        for i, c in enumerate(args.torque):
            row = slice(i * len(args.rho), (i + 1) * len(args.rho))
            best = int(np.argmax(shares[row]))
            cells = [
                ("**" if j == best else "")
                + f"{100 * a:.1f} % ({100 * (a - z):.1f})"
                + ("**" if j == best else "")
                for j, (a, z) in enumerate(zip(shares[row], sizes[row], strict=True))
            ]
            print(f"| {c:g} | " + " | ".join(cells) + " |")
        out["rows"].append(
            {
                "omega_0": w,
                "x": xs.tolist(),
                "clean_share": shares.tolist(),
                "size_cost": sizes.tolist(),
                "seconds": sec,
                "states": n,
            }
        )
    out["machine"] = f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}"
    print(json.dumps(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
