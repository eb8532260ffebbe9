r"""Benchmark: closed-loop recovery rollouts and the connecting-path LP.

* One rollout of ``sweeps/paper_case.toml`` (2 s at 1 kHz, 4 plant substeps): compile time,
  then the steady time of a call (min and median of ``--repeats``).
* ``--batch`` failure states (random velocities at the failure) with ``jax.vmap``: compile
  time and steady rollouts per second.
* The connecting-path LP (eq. 18) on ``--lp-n`` random states, vmapped, against HiGHS
  (``scipy.optimize.linprog``) one state at a time on ``--peer-samples`` of them (the same LP in
  tension space, :func:`jaxcable.reference.connect_lp_highs`), with the largest difference.

    .venv/bin/python benchmarks/rollout.py
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _timed(f, repeats):
    import jax

    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t)
    times.sort()
    return times[0], times[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lp-n", type=int, default=100_000)
    parser.add_argument("--peer-samples", type=int, default=300)
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import dataclasses

    import jax.numpy as jnp
    import numpy as np

    from jaxcable import __version__
    from jaxcable.io import load_case
    from jaxcable.recovery import simulate
    from jaxcable.recovery.connecting import connect_lp
    from jaxcable.reference import connect_lp_highs

    print(f"jaxcable {__version__}, jax {jax.__version__}, {jax.devices()}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores")  # fmt: skip
    loaded = load_case(ROOT / "sweeps" / "paper_case.toml")
    robot, case, settings = loaded.robot, loaded.case, loaded.settings
    sim = jax.jit(simulate)
    t = time.perf_counter()
    jax.block_until_ready(sim(robot, case, settings))
    compile_one = time.perf_counter() - t
    one_min, one_med = _timed(lambda: sim(robot, case, settings), args.repeats)

    rng = np.random.default_rng(0)
    n = args.batch
    v = jnp.asarray(rng.normal(size=(n, 3)) * 0.4)
    batch = dataclasses.replace(
        case, r_fail=jnp.broadcast_to(case.r_fail, (n, 3)), v_fail=v, t_fail=jnp.full(n, 0.5),
        sp=jnp.broadcast_to(case.sp, (n, 3)), broken=jnp.full(n, 2),
    )  # fmt: skip
    many = jax.jit(jax.vmap(lambda c: simulate(robot, c, settings)[1]))
    t = time.perf_counter()
    out = jax.block_until_ready(many(batch))
    compile_many = time.perf_counter() - t
    many_min, many_med = _timed(lambda: many(batch), max(2, args.repeats // 2))
    reached = float(np.mean(np.asarray(out.reached_sp)))

    sp = case.sp
    r = jnp.asarray(rng.uniform([0.2, 0.2, -0.2], [2.2, 1.4, 0.8], size=(args.lp_n, 3)))
    vv = jnp.asarray(rng.normal(size=(args.lp_n, 3)) * 0.6)
    lp = jax.jit(jax.vmap(lambda r_, v_: connect_lp(robot, r_, v_, sp, 2)))
    t = time.perf_counter()
    res = jax.block_until_ready(lp(r, vv))
    compile_lp = time.perf_counter() - t
    lp_min, _ = _timed(lambda: lp(r, vv), args.repeats)
    k = args.peer_samples
    t = time.perf_counter()
    refs = [connect_lp_highs(robot, np.asarray(r[i]), np.asarray(vv[i]), np.asarray(sp), 2)
            for i in range(k)]  # fmt: skip
    peer = (time.perf_counter() - t) / k
    worst, mismatch = 0.0, 0
    for i, ref in enumerate(refs):
        ok = bool(res.ok[i])
        mismatch += int(ok != (ref is not None))
        if ok and ref is not None:
            worst = max(worst, float(np.max(np.abs(np.asarray(res.force[i]) - ref[0]))))

    print()
    print("| what | compile s | steady (min) | steady (median) | throughput |")
    print("|---|---|---|---|---|")
    print(f"| one rollout, 2 s at 1 kHz x 4 substeps | {compile_one:.1f} | {one_min * 1e3:.0f} ms "
          f"| {one_med * 1e3:.0f} ms | {1 / one_min:.1f} rollouts/s |")  # fmt: skip
    print(f"| vmap over {n} failure states | {compile_many:.1f} | {many_min:.2f} s | "
          f"{many_med:.2f} s | {n / many_min:.1f} rollouts/s "
          f"({100 * reached:.0f} % reach the SP) |")  # fmt: skip
    print(f"| connecting-path LP, {args.lp_n:,} states | {compile_lp:.1f} | {lp_min * 1e3:.0f} ms "
          f"| - | {args.lp_n / lp_min:,.0f} LPs/s (HiGHS: {1 / peer:,.0f} LPs/s, "
          f"{peer * args.lp_n / lp_min:,.0f}x) |")  # fmt: skip
    print(f"\nLP against HiGHS on {k} states: {mismatch} feasibility mismatches, largest force "
          f"difference {worst:.1e} N")  # fmt: skip


if __name__ == "__main__":
    main()
