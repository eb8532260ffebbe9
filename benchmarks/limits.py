r"""Benchmark of the acceleration limits, :func:`jaxcable.accel_limits`, against HiGHS.

What it measures, on the paper robot (:func:`jaxcable.paper_robot`, four cables) in float64
with actuator dynamics (``actuator=True``), for two cases: three live cables (``broken=2``,
the paper's cable 3 broken) and four live cables (``broken=None``, intact):

* two JAX callables, timed in the same run, alternately (one call of each per round, so
  that the load of a shared machine hits both alike):

  - the public entry point, called as users call it: ``jaxcable.accel_limits(robot, r, d, v,
    broken=..., actuator=True)`` with no jit of ours around it (it jits itself: validation in
    Python, then one compiled program for conversion, broadcasting, the kernel in tiles of
    ``jaxcable.batching.TILE`` samples and the NaN-derivative term; a second call does not
    recompile);
  - the kernel alone, the previous path: :func:`jaxcable.limits_kernel` vmapped over all the
    samples at once and jitted once (XLA's default options), the robot and ``broken`` passed
    as (traced) arguments as the entry point does;
  - the same public call of a baseline tree (``--baseline``, default 0.2 = ``8043bf6``),
    extracted with ``git archive`` and imported as ``jaxcable_base`` in this process (as
    ``benchmarks/rollout_rate.py`` does), on the same samples, in the same rounds;

  for each, the compile time (the wall time of the first call on the full batch: trace,
  compile and one run), reported apart, and the steady state: the minimum and the median wall
  time over ``--repeats`` further calls on all ``--n`` samples (each waited on with
  ``jax.block_until_ready``), reported as limit pairs per second, a pair being
  ``(a_min, a_max)`` for one sample; the entry/kernel ratio of the min-time rates, and a check
  that both give the same limits;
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
    .venv/bin/python benchmarks/limits.py --quick    # 10^5 samples, 200 peer samples

The headline rate (``jax_pairs_per_s_*`` in the JSON, "JAX steady" in the table) is the
public entry point's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jax
import numpy as np
from rollout_rate import _baseline_package  # noqa: E402  (benchmarks/)

import jaxcable as jc
from jaxcable.limits.api import limits_kernel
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


def entry_point(robot, broken):
    """The public call, as users make it (no jit of ours: ``accel_limits`` jits itself)."""
    return lambda r, d, v: jc.accel_limits(robot, r, d, v, broken=broken, actuator=True)


def baseline_entry_point(pkg, broken):
    """The baseline tree's public call, on its own paper robot."""
    robot = pkg.paper_robot()
    return lambda r, d, v: pkg.accel_limits(robot, r, d, v, broken=broken, actuator=True)


def same_limits(a, b) -> bool:
    """Equal feasibility and NaN pattern, limits equal to rounding (the tiled entry point's
    kernel is compiled for another shape: XLA may contract other products into FMAs)."""
    if not np.array_equal(a[2], b[2]):
        return False
    return all(
        np.array_equal(np.isnan(x), np.isnan(y))
        and np.allclose(x, y, rtol=1e-11, atol=1e-11, equal_nan=True)
        for x, y in zip(a[:2], b[:2], strict=True)
    )


def kernel_alone(robot, broken):
    """:func:`jaxcable.limits_kernel` vmapped over the samples, jitted once; the robot and a
    scalar ``broken`` are traced arguments (as in the entry point: one program for all)."""
    b = None if broken is None else np.int64(broken)
    vmapped = jax.jit(
        jax.vmap(
            lambda rob, r_, d_, v_, b_: limits_kernel(rob, r_, d_, v_, b_, actuator=True),
            in_axes=(None, 0, 0, 0, None),
        )
    )
    return lambda r, d, v: vmapped(robot, r, d, v, b)


def bench_jax(calls: dict, r, d, v, repeats: int) -> dict:
    """Per callable ``f(r, d, v)``: the first call (compile + run), then ``repeats`` steady
    calls, taken in rounds (one call of each callable per round: the load of a shared machine
    falls on all alike); each call waited on with ``jax.block_until_ready``."""
    res = {}
    for name, call in calls.items():
        t0 = time.perf_counter()
        out = jax.block_until_ready(call(r, d, v))
        res[name] = {"compile_s": time.perf_counter() - t0, "times_s": [], "out": out}
    for _ in range(repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            jax.block_until_ready(call(r, d, v))
            res[name]["times_s"].append(time.perf_counter() - t0)
    for info in res.values():
        out = info.pop("out")
        info.update(
            min_s=min(info["times_s"]),
            median_s=statistics.median(info["times_s"]),
            dtype=str(out.a_max.dtype),
            limits=tuple(np.asarray(x) for x in out),
        )
    return res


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


def run_case(robot, data, peer_data, name, broken, k, repeats, base=None) -> dict:
    n = data[0].shape[0]
    print(f"\n== {name}: N = {n:,}, actuator=True ==", flush=True)
    calls = {"entry": entry_point(robot, broken), "kernel": kernel_alone(robot, broken)}
    if base is not None:
        calls["baseline"] = baseline_entry_point(base, broken)
    both = bench_jax(calls, *data, repeats)
    res, ker = both["entry"], both["kernel"]
    jax_limits = res.pop("limits")
    ker_limits = ker.pop("limits")
    same = same_limits(jax_limits, ker_limits)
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
        "kernel_compile_s": ker["compile_s"],
        "kernel_times_s": ker["times_s"],
        "kernel_min_s": ker["min_s"],
        "kernel_median_s": ker["median_s"],
        "kernel_pairs_per_s_min_time": n / ker["min_s"],
        "kernel_pairs_per_s_median": n / ker["median_s"],
        "entry_over_kernel_min_time": ker["min_s"] / res["min_s"],
        "entry_equals_kernel": bool(same),
        "feasible_fraction": feasible_fraction,
        "peers": {},
    }
    labels = [("entry point", res, "jax"), ("kernel alone", ker, "kernel")]
    if base is not None:
        bas = both["baseline"]
        case.update(
            baseline_compile_s=bas["compile_s"],
            baseline_times_s=bas["times_s"],
            baseline_pairs_per_s_min_time=n / bas["min_s"],
            baseline_pairs_per_s_median=n / bas["median_s"],
            entry_over_baseline_min_time=bas["min_s"] / res["min_s"],
            entry_equals_baseline=same_limits(jax_limits, bas.pop("limits")),
        )
        labels.append(("baseline entry point", bas, "baseline"))
    for label, info, key in labels:
        print(f"JAX {label}: first call (compile + run) {info['compile_s']:.3f} s")
        print(
            f"JAX {label}: steady state over {repeats} calls: min {info['min_s']:.4f} s "
            f"({case[key + '_pairs_per_s_min_time']:,.0f} pairs/s), median "
            f"{info['median_s']:.4f} s ({case[key + '_pairs_per_s_median']:,.0f} pairs/s); "
            f"dtype {info['dtype']}"
        )
    print(
        f"entry point / kernel (min-time rates): {case['entry_over_kernel_min_time']:.3f}; "
        f"same limits: {same}"
    )
    if base is not None:
        print(
            f"entry point / baseline (min-time rates): {case['entry_over_baseline_min_time']:.3f}; "
            f"same limits: {case['entry_equals_baseline']}"
        )
    print(f"feasible fraction: {feasible_fraction:.4f}")
    p = peer_data[0].shape[0]
    if p == 0:
        return case
    highs = HighsLimits(actuator=True)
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

    def base(case, key, fmt=lambda x: f"{x:,.0f}"):
        return fmt(case[key]) if key in case else "n/a"

    header = (
        "| case | JAX compile s | JAX steady pairs/s (min-time) | JAX median pairs/s "
        "| kernel alone pairs/s (min-time) | entry / kernel "
        "| baseline pairs/s (min-time) | entry / baseline "
        "| linprog pairs/s | highspy pairs/s | speedup vs highspy | feasible fraction |"
    )
    lines = [header, "|" + "---|" * 12]
    for c in cases:
        lines.append(
            f"| {c['case']} | {c['jax_compile_s']:.2f} | {c['jax_pairs_per_s_min_time']:,.0f} "
            f"| {c['jax_pairs_per_s_median']:,.0f} "
            f"| {c['kernel_pairs_per_s_min_time']:,.0f} | {c['entry_over_kernel_min_time']:.2f} "
            f"| {base(c, 'baseline_pairs_per_s_min_time')} "
            f"| {base(c, 'entry_over_baseline_min_time', lambda x: f'{x:.2f}')} "
            f"| {peer(c, 'linprog', 'pairs_per_s')} | {peer(c, 'highspy', 'pairs_per_s')} "
            f"| {peer(c, 'highspy', 'speedup_of_jax', times)} "
            f"| {c['feasible_fraction']:.4f} |"
        )
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--n", type=int, default=None, help="random (r, d, v) samples (default 10^6)"
    )
    parser.add_argument(
        "--peer-samples",
        type=int,
        default=None,
        help="samples the HiGHS peers solve (their rate is extrapolated); 0 skips them "
        "(default 2000)",
    )
    parser.add_argument(
        "--repeats", type=int, default=5, help="timed steady-state calls of each JAX callable"
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a short run: --n 100000 --peer-samples 200 unless given",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random samples")
    parser.add_argument("--json", metavar="PATH", help="also write the results to this file")
    parser.add_argument(
        "--baseline",
        default="8043bf6",
        metavar="COMMIT",
        help="also time this commit's accel_limits in the same rounds (default 8043bf6, the "
        "0.2 release); 'none' skips it",
    )
    args = parser.parse_args(argv)
    if args.n is None:
        args.n = 100_000 if args.quick else 1_000_000
    if args.peer_samples is None:
        args.peer_samples = 200 if args.quick else 2000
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
    with tempfile.TemporaryDirectory() as tmp:
        base = None
        if args.baseline.lower() != "none":
            sys.path.insert(0, tmp)
            base = import_module(_baseline_package(args.baseline, Path(tmp)))
            print(f"baseline: {args.baseline} (imported as {base.__name__})")
        cases = [
            run_case(robot, data, peer_data, name, broken, k, args.repeats, base)
            for name, broken, k in CASES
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
