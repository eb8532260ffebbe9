r"""Benchmark: compile and run times of programs with and without the rollout programs'
compile options (:mod:`jaxcable.xla`), paired.

Each round starts two fresh processes, one compiling every program with XLA's defaults and
one with :data:`jaxcable.xla.ROLLOUT_OPTIONS` (``jax.jit(..., compiler_options=...)``), in
alternating order from round to round, without a persistent cache: a machine whose speed
drifts within the minute (this 2-core one does, by 15-30 %) moves both alike. A fresh process
per variant, as a command-line run compiles: compiled in one process one after the other, the
second compilation of a program ran faster whatever its options, which hid half of the
difference. Programs, on one CPU device, float64:

* ``simulate``: the paper case's single rollout (``sweeps/paper_case.toml``);
* ``rollout_batch``: the batch rollout over ``--states`` seeded random failure states of
  cable 3 (a study's chunk);
* ``tune_jacobian``: the safe-pose tuner's forward-mode Jacobian of the rollout over 16 of
  those states (3 tangents);
* ``limits3``, ``limits4``: ``accel_limits`` (actuator rows) on 10^6 random pairs with 3 and
  4 live cables (the options are *not* used there: this shows why).

Reported per program: the medians over rounds of the compile time [s] and of the steady run
time (best of 3 calls), the median of the per-round ratios options / defaults, and the largest
relative difference between the two variants' outputs (rounding, not bitwise).

    .venv/bin/python benchmarks/compile_flags.py                # 3 rounds, ~8 min here
    .venv/bin/python benchmarks/compile_flags.py --rounds 5 --states 512
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from rollout_rate import failure_cases, failure_states  # noqa: E402  (benchmarks/)

import jaxcable as jc  # noqa: E402
from jaxcable.design.objectives import DEFAULT_WEIGHTS  # noqa: E402
from jaxcable.design.tune import _terms_jacobian  # noqa: E402
from jaxcable.recovery import rollout  # noqa: E402
from jaxcable.xla import ROLLOUT_OPTIONS  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _programs(n_states: int) -> dict:
    cf = jc.load_case(os.path.join(ROOT, "sweeps", "paper_case.toml"))
    rng = np.random.default_rng(0)
    cases = failure_cases(jc, cf, *failure_states(rng, n_states))
    small = jax.tree_util.tree_map(lambda x: x[:16], cases)
    core = _terms_jacobian("clean", 0.05, DEFAULT_WEIGHTS)
    n = 1_000_000
    rl = jnp.asarray(rng.uniform([0.2, 0.2, 0.1], [2.2, 1.4, 0.8], (n, 3)))
    dl = jnp.asarray(rng.normal(size=(n, 3)))
    vl = jnp.asarray(rng.normal(size=(n, 3)) * 0.3)
    robot = jc.paper_robot()
    # Each function calls the package's jits traced (plain, inlined): the outer jit's options
    # are the ones compared.
    return {
        "simulate": (lambda c: jc.simulate(cf.robot, c, cf.settings), (cf.case,)),
        "rollout_batch": (lambda c: rollout.rollout(cf.robot, c, cf.settings)[1], (cases,)),
        "tune_jacobian": (lambda c: core.__wrapped__(cf.robot, cf.settings, c), (small,)),
        "limits3": (lambda r, d, v: jc.accel_limits(robot, r, d, v, broken=2), (rl, dl, vl)),
        "limits4": (lambda r, d, v: jc.accel_limits(robot, r, d, v), (rl, dl, vl)),
    }


def _time(fn, args, options):
    t = time.perf_counter()
    compiled = jax.jit(fn, compiler_options=options or None).lower(*args).compile()
    compile_s = time.perf_counter() - t
    y = jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    flat = np.concatenate([np.ravel(np.asarray(x, float)) for x in jax.tree_util.tree_leaves(y)])
    return compile_s, best, flat


def _child(variant: str, n_states: int, out: str) -> None:
    options = dict(ROLLOUT_OPTIONS) if variant == "options" else {}
    times, values = {}, {}
    for name, (fn, fargs) in _programs(n_states).items():
        c, r, values[name] = _time(fn, fargs, options)
        times[name] = {"compile_s": c, "run_s": r}
    np.savez(out, **values)
    print(json.dumps(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--states", type=int, default=256)
    parser.add_argument("--child", nargs=2, metavar=("VARIANT", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(args.child[0], args.states, args.child[1])
    if not ROLLOUT_OPTIONS:
        raise SystemExit("no compile options apply to this jaxlib (jaxcable.xla.MEASURED)")
    variants = ("defaults", "options")
    runs = {v: [] for v in variants}
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for var in variants if k % 2 == 0 else variants[::-1]:
                res = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--states",
                        str(args.states),
                        "--child",
                        var,
                        f"{tmp}/{var}.npz",
                    ],
                    capture_output=True,
                    text=True,
                    env=env,
                    check=True,
                )
                runs[var].append(json.loads(res.stdout.strip().splitlines()[-1]))
            print(
                f"round {k + 1}: "
                + ", ".join(
                    f"{v} simulate compile {runs[v][-1]['simulate']['compile_s']:.1f} s"
                    for v in variants
                ),
                flush=True,
            )
        outs = {v: np.load(f"{tmp}/{v}.npz") for v in variants}
        outs = {v: {key: outs[v][key] for key in outs[v].files} for v in variants}
    table = {}
    for name in runs["defaults"][0]:
        times = {
            v: {w: [r[name][w] for r in runs[v]] for w in ("compile_s", "run_s")} for v in variants
        }
        x, y = outs["defaults"][name], outs["options"][name]
        both = np.isfinite(x) & np.isfinite(y)
        row = {}
        for what in ("compile_s", "run_s"):
            dv, ov = np.asarray(times["defaults"][what]), np.asarray(times["options"][what])
            row[what] = {
                "defaults": round(float(np.median(dv)), 4),
                "options": round(float(np.median(ov)), 4),
                "ratio_median": round(float(np.median(ov / dv)), 3),
            }
        row["max_rel_diff"] = float(
            np.max(np.abs(x[both] - y[both]) / np.maximum(np.abs(x[both]), 1.0), initial=0.0)
        )
        row["same_nan"] = bool(np.array_equal(np.isnan(x), np.isnan(y)))
        table[name] = row
        c, r = row["compile_s"], row["run_s"]
        print(
            f"{name}: compile {c['defaults']:.2f} -> {c['options']:.2f} s "
            f"(x{c['ratio_median']}), run {r['defaults']:.4f} -> {r['options']:.4f} s "
            f"(x{r['ratio_median']}), max rel diff {row['max_rel_diff']:.1e}",
            flush=True,
        )
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
        "jax": jax.__version__,
        "devices": jax.device_count(),
        "options": ROLLOUT_OPTIONS,
        "rounds": args.rounds,
        "states": args.states,
        "programs": table,
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
