r"""Benchmark: the whole Fig. 5/6 sweep through the CLI, writing included, against HiGHS.

Runs ``jaxcable sweep sweeps/fig5_fig6.toml`` at ``--nx`` x ``--ny`` points (both variants,
float64) in this process after importing JAX, timing the CLI call end to end (parsing,
compilation, computation, Zarr writing); then a second time into a fresh store (compilation
cached in memory, i.e. the steady cost of a sweep in a notebook). The peer: the same map point
by point with scipy's HiGHS (``linprog``) and ``highspy`` (a reused model) on a random sample of
grid points, both variants, extrapolated to the full map, and checked against the store.

    .venv/bin/python benchmarks/sweep_fig5.py                 # 2401 x 1601 (7.7 M pairs)
    .venv/bin/python benchmarks/sweep_fig5.py --nx 481 --ny 321 --peer-samples 200
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--nx", type=int, default=2401)
    parser.add_argument("--ny", type=int, default=1601)
    parser.add_argument("--peer-samples", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    t0 = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import xarray as xr

    from jaxcable import __version__
    from jaxcable.cli import main as cli
    from jaxcable.model import paper_robot
    from jaxcable.reference import HighsLimits, limits_linprog

    t_import = time.perf_counter() - t0
    print(f"jaxcable {__version__}, jax {jax.__version__}, {jax.devices()}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"import {t_import:.2f} s")  # fmt: skip
    work = Path(tempfile.mkdtemp())
    sets = ["--set", f"grid.x.num={args.nx}", "--set", f"grid.y.num={args.ny}"]
    times = []
    for run in ("cold", "warm"):
        out = work / f"{run}.zarr"
        t = time.perf_counter()
        rc = cli(["sweep", str(ROOT / "sweeps/fig5_fig6.toml"), *sets, "--out", str(out),
                  "--no-progress"])  # fmt: skip
        times.append(time.perf_counter() - t)
        assert rc == 0
    ds = xr.open_dataset(work / "cold.zarr", engine="zarr", consolidated=False)
    pairs = int(ds.a_max.size)
    size = sum(f.stat().st_size for f in (work / "cold.zarr").rglob("*") if f.is_file())

    # The peer, point by point on a sample of the same grid (both variants).
    rng = np.random.default_rng(args.seed)
    robot = paper_robot()
    sp = np.asarray(ds.attrs["target"])
    ix = rng.integers(0, ds.sizes["x"], args.peer_samples)
    iy = rng.integers(0, ds.sizes["y"], args.peer_samples)
    peers = {}
    worst = 0.0
    mismatch = 0
    for act_i, act in enumerate((False, True)):
        r = np.stack([ds.x.values[ix], ds.y.values[iy], np.full(len(ix), 0.3)], -1)
        d = sp - r
        ours_hi = ds.a_max.values[act_i, ix, iy, 0]
        ours_ok = ds.feasible.values[act_i, ix, iy, 0]
        highs = HighsLimits(actuator=act)
        for name, solve in (
            ("linprog", partial(limits_linprog, actuator=act)),
            ("highspy", highs),
        ):
            t = time.perf_counter()
            res = [solve(robot, r[i], d[i], np.zeros(3), 2) for i in range(len(r))]
            dt = time.perf_counter() - t
            peers.setdefault(name, 0.0)
            peers[name] += dt
            for (_lo, hi, ok), o_hi, o_ok in zip(res, ours_hi, ours_ok, strict=True):
                mismatch += int(bool(ok) != bool(o_ok))
                if ok and o_ok:
                    worst = max(worst, abs(hi - o_hi) / max(1.0, abs(hi)))
    shutil.rmtree(work)
    per_pair = {k: v / (2 * args.peer_samples) for k, v in peers.items()}
    print()
    print("| map | pairs | CLI sweep, first (compile + compute + write) s | second s | store MB | "
          "linprog est. s | highspy est. s | speedup vs highspy |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    print(
        f"| {args.nx} x {args.ny} x 2 variants | {pairs:,} | {times[0]:.2f} | {times[1]:.2f} | "
        f"{size / 1e6:.0f} | {per_pair['linprog'] * pairs:,.0f} | "
        f"{per_pair['highspy'] * pairs:,.0f} | {per_pair['highspy'] * pairs / times[0]:,.0f}x |"
    )
    print(f"\npeers on {args.peer_samples} random grid points x 2 variants: feasibility "
          f"mismatches {mismatch}, largest relative a_max difference {worst:.1e}")  # fmt: skip


if __name__ == "__main__":
    main()
