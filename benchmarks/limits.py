r"""Benchmark of the acceleration-limit kernel :func:`jaxcable.accel_limits` against HiGHS.

What it measures, on the paper robot (:func:`jaxcable.paper_robot`, four cables) in float64
with actuator dynamics (``actuator=True``), for two cases: three live cables (``broken=2``,
the paper's cable 3 broken) and four live cables (``broken=None``, intact):

* JAX compile time: the wall time of the first call on the full batch (trace, compile and
  one run), reported apart from the steady state;
* JAX steady state: the minimum and the median wall time over ``--repeats`` further calls on
  all ``--n`` samples (each waited on with ``jax.block_until_ready``), reported as limit pairs
  per second, a pair being ``(a_min, a_max)`` for one sample;
* the same limits from two HiGHS peers on the first ``--peer-samples`` samples, one sample at
  a time: ``scipy.optimize.linprog(method="highs")`` building one model per LP
  (:func:`jaxcable.reference.limits_linprog`) and ``highspy`` with one reused, warm-started
  model (:class:`jaxcable.reference.HighsLimits`). Each pair is two LP solves (min and max;
  an infeasible sample stops after the first). One untimed warm-up solve precedes each timed
  loop. Their rate is extrapolated from those samples;
* agreement of each peer with JAX on those samples (largest absolute difference of ``a_min``
  and ``a_max`` where both are feasible, and the number of feasibility mismatches);
* the fraction of feasible samples and the speedup of JAX over each peer.

The samples are seeded and shared by both cases: positions ``r`` uniform in the box
x in [-0.2, 2.6], y in [-0.2, 1.8], z in [-0.5, 0.95] m, directions ``d`` standard normal
(normalised by the kernel), velocities ``v`` standard normal scaled by 1/sqrt(3) (an RMS
speed of 1 m/s). The JAX side is one batched call; only the HiGHS peers loop over samples.

It prints the machine, the library versions and a Markdown table for ``BENCHMARKS.md``.

Run from the repository root (needs the test extras: scipy and highspy)::

    .venv/bin/python benchmarks/limits.py
    .venv/bin/python benchmarks/limits.py --n 20000 --peer-samples 200 --repeats 2
    .venv/bin/python benchmarks/limits.py --json limits.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from importlib.metadata import PackageNotFoundError, version

import jax
import numpy as np

import jaxcable as jc
from jaxcable.reference import HighsLimits, limits_linprog

jax.config.update("jax_enable_x64", True)

#: Box of sampled positions [m]: (low, high) for x, y, z.
BOX = ((-0.2, 2.6), (-0.2, 1.8), (-0.5, 0.95))

#: Benchmarked cases: (name, ``broken`` index or None, number of live cables).
CASES = (("3 live cables (broken=2)", 2, 3), ("4 live cables (intact)", None, 4))


def cpu_model() -> str:
    """The CPU model name, from ``lscpu`` or ``/proc/cpuinfo``, else ``platform.processor()``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.strip().lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


def machine_info() -> dict:
    return {
        "cpu": cpu_model(),
        "platform_processor": platform.processor(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "jaxlib": package_version("jaxlib"),
        "jax_devices": [str(dev) for dev in jax.devices()],
        "numpy": np.__version__,
        "scipy": package_version("scipy"),
        "highspy": package_version("highspy"),
        "jaxcable": jc.__version__,
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def draw_samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded ``(r, d, v)``, each ``(n, 3)`` float64 (see the module docstring)."""
    rng = np.random.default_rng(seed)
    low, high = np.array(BOX).T
    r = rng.uniform(low, high, size=(n, 3))
    d = rng.standard_normal((n, 3))
    v = rng.standard_normal((n, 3)) / np.sqrt(3.0)
    return r, d, v


def bench_jax(robot, r, d, v, broken, repeats: int) -> dict:
    """Compile time, steady-state times and the limits of one batched JAX call."""
    call = lambda: jc.accel_limits(robot, r, d, v, broken=broken, actuator=True)  # noqa: E731
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(call())
        times.append(time.perf_counter() - t0)
    return {
        "compile_s": compile_s,
        "times_s": times,
        "min_s": min(times),
        "median_s": statistics.median(times),
        "dtype": str(out.a_max.dtype),
        "limits": tuple(np.asarray(x) for x in out),
    }


def bench_peer(solve, r, d, v) -> dict:
    """Wall time and limits of ``solve(r_i, d_i, v_i)`` over the samples, one at a time, after
    one untimed warm-up solve of the first sample (lazy imports, building the highspy model)."""
    p = r.shape[0]
    solve(r[0], d[0], v[0])
    a_min, a_max = np.full(p, np.nan), np.full(p, np.nan)
    feasible = np.zeros(p, bool)
    t0 = time.perf_counter()
    for i in range(p):
        a_min[i], a_max[i], feasible[i] = solve(r[i], d[i], v[i])
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "limits": (a_min, a_max, feasible)}


def agreement(jax_limits, peer_limits) -> dict:
    """Largest |difference| of a_min and a_max where both are feasible, and how many samples
    the two call feasible differently."""
    j_min, j_max, j_feas = jax_limits
    p_min, p_max, p_feas = peer_limits
    p = len(p_feas)
    j_min, j_max, j_feas = j_min[:p], j_max[:p], j_feas[:p].astype(bool)
    both = j_feas & p_feas
    diff = lambda a, b: float(np.max(np.abs(a[both] - b[both]))) if both.any() else 0.0  # noqa: E731
    return {
        "max_abs_diff_a_min": diff(j_min, p_min),
        "max_abs_diff_a_max": diff(j_max, p_max),
        "feasibility_mismatches": int(np.sum(j_feas != p_feas)),
        "compared_feasible": int(both.sum()),
    }


def run_case(robot, data, peer_data, name, broken, k, repeats) -> dict:
    n = data[0].shape[0]
    print(f"\n== {name}: N = {n:,}, actuator=True ==", flush=True)
    res = bench_jax(robot, *data, broken, repeats)
    jax_limits = res.pop("limits")
    feasible_fraction = float(np.mean(jax_limits[2]))
    case = {
        "case": name,
        "broken": broken,
        "live_cables": k,
        "n": n,
        "jax_compile_s": res["compile_s"],
        "jax_times_s": res["times_s"],
        "jax_min_s": res["min_s"],
        "jax_median_s": res["median_s"],
        "jax_pairs_per_s_min_time": n / res["min_s"],
        "jax_pairs_per_s_median": n / res["median_s"],
        "jax_dtype": res["dtype"],
        "feasible_fraction": feasible_fraction,
        "peers": {},
    }
    print(f"JAX first call (compile + run): {res['compile_s']:.3f} s")
    print(
        f"JAX steady state over {repeats} calls: min {res['min_s']:.4f} s "
        f"({case['jax_pairs_per_s_min_time']:,.0f} pairs/s), median {res['median_s']:.4f} s "
        f"({case['jax_pairs_per_s_median']:,.0f} pairs/s); dtype {res['dtype']}"
    )
    print(f"feasible fraction: {feasible_fraction:.4f}")
    p = peer_data[0].shape[0]
    if p == 0:
        return case
    highs = HighsLimits(k, True)
    peers = {
        "linprog": lambda r_, d_, v_: limits_linprog(robot, r_, d_, v_, broken, True),
        "highspy": lambda r_, d_, v_: highs(robot, r_, d_, v_, broken),
    }
    for peer, solve in peers.items():
        out = bench_peer(solve, *peer_data)
        rate = p / out["seconds"]
        agree = agreement(jax_limits, out["limits"])
        speedup = case["jax_pairs_per_s_min_time"] / rate
        case["peers"][peer] = {
            "samples": p,
            "seconds": out["seconds"],
            "pairs_per_s": rate,
            "speedup_of_jax": speedup,
            **agree,
        }
        print(
            f"{peer}: {p:,} samples in {out['seconds']:.3f} s = {rate:,.0f} pairs/s; "
            f"JAX speedup {times(speedup)}"
        )
        print(
            f"  vs JAX on {p:,} samples: max |d a_min| {agree['max_abs_diff_a_min']:.3e}, "
            f"max |d a_max| {agree['max_abs_diff_a_max']:.3e} m/s^2 "
            f"({agree['compared_feasible']:,} feasible compared), "
            f"feasibility mismatches: {agree['feasibility_mismatches']}"
        )
    return case


def times(x: float) -> str:
    """A speedup factor: whole numbers from 100 up, three significant digits below."""
    return f"{x:,.0f}x" if x >= 100 else f"{x:.3g}x"


def markdown_table(cases: list[dict]) -> str:
    def peer(case, name, key, fmt=lambda x: f"{x:,.0f}"):
        info = case["peers"].get(name)
        return fmt(info[key]) if info else "n/a"

    header = (
        "| case | JAX compile s | JAX steady pairs/s (min-time) | JAX median pairs/s "
        "| linprog pairs/s | highspy pairs/s | speedup vs highspy | feasible fraction |"
    )
    lines = [header, "|" + "---|" * 8]
    for c in cases:
        lines.append(
            f"| {c['case']} | {c['jax_compile_s']:.2f} | {c['jax_pairs_per_s_min_time']:,.0f} "
            f"| {c['jax_pairs_per_s_median']:,.0f} "
            f"| {peer(c, 'linprog', 'pairs_per_s')} | {peer(c, 'highspy', 'pairs_per_s')} "
            f"| {peer(c, 'highspy', 'speedup_of_jax', times)} "
            f"| {c['feasible_fraction']:.4f} |"
        )
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="random (r, d, v) samples")
    parser.add_argument(
        "--peer-samples",
        type=int,
        default=2000,
        help="samples the HiGHS peers solve (their rate is extrapolated); 0 skips them",
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed steady-state JAX calls")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random samples")
    parser.add_argument("--json", metavar="PATH", help="also write the results to this file")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error("--n must be at least 1")
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    if args.peer_samples < 0:
        parser.error("--peer-samples must be non-negative")
    args.peer_samples = min(args.peer_samples, args.n)
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    info = machine_info()
    robot = jc.paper_robot()
    print("machine:")
    for key, value in info.items():
        print(f"  {key}: {value}")
    print(f"  robot dtype: {robot.anchors.dtype}")
    print(
        f"settings: n={args.n:,} peer_samples={args.peer_samples:,} repeats={args.repeats} "
        f"seed={args.seed}"
    )
    data = draw_samples(args.n, args.seed)
    peer_data = tuple(x[: args.peer_samples] for x in data)
    data = tuple(jax.device_put(x) for x in data)
    cases = [
        run_case(robot, data, peer_data, name, broken, k, args.repeats) for name, broken, k in CASES
    ]
    table = markdown_table(cases)
    print("\nMarkdown table (speedup = JAX min-time rate / peer rate):\n")
    print(table)
    results = {
        "benchmark": "accel_limits",
        "settings": vars(args),
        "machine": info,
        "cases": cases,
        "markdown": table,
    }
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
        print(f"\nwrote {args.json}")
    return results


if __name__ == "__main__":
    main()
