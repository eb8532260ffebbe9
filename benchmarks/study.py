r"""Benchmark: batched recovery rollouts (failure studies) against the 0.1 path, in one run.

Rollouts of ``sweeps/paper_case.toml``'s strategy (2 s at 1 kHz, 4 plant substeps, exact
limits, LP connecting path) for seeded random failure states (cable 3 broken, positions in
the frame, speeds 0-1 m/s in all directions, failure at 0.5 s):

* **0.1** (``--baseline``, default commit 75f60d1, extracted with ``git archive`` and run in a
  subprocess): one jitted rollout in a loop, and ``jax.vmap`` over ``--vmap`` states;
* **now, one rollout at a time**: ``jaxcable.simulate`` in a loop;
* **now, jax.vmap(simulate)** over ``--vmap`` states (the batch-of-one code under vmap);
* **now, the batch path**: ``jaxcable.simulate_batch`` over ``--batch`` states, on one CPU
  device and (a subprocess with ``--xla_force_host_platform_device_count``) on one device per
  core;
* the parts of one control step (per sample, vmapped over ``--batch``): the plant substep,
  sensing, the line step and the limits kernel, against a count of their floating-point work.

Compile times are reported apart (the first call); steady times are the best of
``--repeats``.

    .venv/bin/python benchmarks/study.py            # ~10 minutes on a 2-core machine
    .venv/bin/python benchmarks/study.py --quick    # smaller batches, no baseline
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
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_STATES = """
import numpy as np
def states(n, seed=0):
    rng = np.random.default_rng(seed)
    r = rng.uniform([0.4, 0.3, 0.1], [2.0, 1.3, 0.6], size=(n, 3))
    v = rng.normal(size=(n, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0, 1, (n, 1))
    return r, v
"""

_BASELINE = (
    _STATES
    + """
import json, sys, time, dataclasses
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jaxcable.config import load_case
from jaxcable.simulate import FailureCase, simulate
robot, case, settings, _ = load_case(sys.argv[1])
n_loop, n_vmap, repeats = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
r, v = states(max(n_loop, n_vmap))
sim = jax.jit(simulate)
def one(i):
    c = dataclasses.replace(case, r_fail=jnp.asarray(r[i]), v_fail=jnp.asarray(v[i]))
    return sim(robot, c, settings)[1]
t = time.perf_counter(); jax.block_until_ready(one(0)); compile_one = time.perf_counter() - t
t = time.perf_counter()
for i in range(n_loop):
    jax.block_until_ready(one(i))
loop = (time.perf_counter() - t) / n_loop
batch = FailureCase(r_fail=jnp.asarray(r[:n_vmap]), v_fail=jnp.asarray(v[:n_vmap]),
                    t_fail=jnp.full(n_vmap, 0.5), sp=jnp.broadcast_to(case.sp, (n_vmap, 3)),
                    broken=jnp.full(n_vmap, 2))
f = jax.jit(jax.vmap(lambda c: simulate(robot, c, settings)[1]))
t = time.perf_counter(); jax.block_until_ready(f(batch)); compile_vmap = time.perf_counter() - t
times = []
for _ in range(repeats):
    t = time.perf_counter(); jax.block_until_ready(f(batch)); times.append(time.perf_counter() - t)
print(json.dumps(dict(compile_one=compile_one, loop_s=loop, compile_vmap=compile_vmap,
                      vmap_s=min(times), n_vmap=n_vmap)))
"""
)

_BATCH = (
    _STATES
    + """
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jaxcable as jc
from jaxcable.io import load_case
loaded = load_case(sys.argv[1])
n, repeats = int(sys.argv[2]), int(sys.argv[3])
r, v = states(n)
cases = jc.FailureCase(r_fail=jnp.asarray(r), v_fail=jnp.asarray(v), t_fail=jnp.full(n, 0.5),
                       sp=jnp.broadcast_to(loaded.case.sp, (n, 3)), broken=jnp.full(n, 2))
f = lambda: jc.simulate_batch(loaded.robot, cases, loaded.settings)
t = time.perf_counter(); s = jax.block_until_ready(f()); first = time.perf_counter() - t
times = []
for _ in range(repeats):
    t = time.perf_counter(); s = jax.block_until_ready(f()); times.append(time.perf_counter() - t)
print(json.dumps(dict(devices=len(jax.devices()), first=first, steady=min(times), n=n,
                      clean=float(s.clean.mean()), reached=float(s.reached_sp.mean()))))
"""
)


def _run(script: str, args: list[str], env=None, cwd=None) -> dict:
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                         env=env, cwd=cwd)  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def _baseline(commit: str, case: Path, n_loop: int, n_vmap: int, repeats: int) -> dict | None:
    with tempfile.TemporaryDirectory() as tmp:
        try:
            archive = subprocess.run(["git", "archive", commit], cwd=ROOT, capture_output=True,
                                     check=True).stdout  # fmt: skip
        except (subprocess.CalledProcessError, FileNotFoundError) as err:
            print(f"baseline {commit}: cannot extract ({err}); skipped", file=sys.stderr)
            return None
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        env = {**os.environ, "PYTHONPATH": tmp, "XLA_FLAGS": ""}
        return _run(_BASELINE, [str(Path(tmp) / "sweeps" / case.name), str(n_loop), str(n_vmap),
                                str(repeats)], env=env, cwd=tmp)  # fmt: skip


def _parts(loaded, n: int, repeats: int) -> dict:
    """ns per sample of the parts of a control step, vmapped over ``n`` samples (a scan of 50
    steps amortises dispatch)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxcable.recovery.rollout as ro
    from jaxcable.limits.api import limits_kernel
    from jaxcable.recovery.planner import line_advance
    from jaxcable.recovery.plant import plant_accelerations, plant_integrate, plant_tensions_warm

    robot, settings = loaded.robot, loaded.settings
    rng = np.random.default_rng(1)
    cases = jax.vmap(lambda r, v: loaded.case.__class__(
        r_fail=r, v_fail=v, t_fail=loaded.case.t_fail, sp=loaded.case.sp,
        broken=loaded.case.broken))(jnp.asarray(rng.uniform([0.4, 0.3, 0.1], [2.0, 1.3, 0.6],
                                                            (n, 3))),
                                    jnp.asarray(rng.normal(size=(n, 3)) * 0.3))  # fmt: skip
    carry, l0 = jax.vmap(lambda c: ro._init(robot, c, settings))(cases)
    steps = 50

    def timed(f, x):
        g = jax.jit(lambda x: jax.lax.scan(lambda c, _: (f(c), None), x, None, length=steps)[0])
        jax.block_until_ready(g(x))
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(g(x))
            best = min(best, time.perf_counter() - t)
        return best / steps / n * 1e9

    def plant(cr):
        c = jnp.full((n, 4), -0.5)
        alive = jnp.ones((n, 4))
        tau, taut, _, _ = jax.vmap(lambda s_, c_, l_, a_, tp: plant_tensions_warm(
            robot, s_, c_, l_, a_, 200.0, tp))(cr.plant, c, l0, alive, cr.taut)  # fmt: skip
        rdd, thdd = jax.vmap(lambda s_, c_, t_: plant_accelerations(robot, s_, c_, t_))(
            cr.plant, c, tau)  # fmt: skip
        st = jax.vmap(lambda s_, a_, b_: plant_integrate(s_, a_, b_, 2.5e-4))(cr.plant, rdd, thdd)
        return cr._replace(plant=st, taut=taut)

    ctx = ro.StepContext(robot, settings, jnp.asarray(0.6), 1.0 / settings.rate, 1)

    def sense(cr):
        s = jax.vmap(lambda c, l, cr_: ro.sense(ctx, c, l, cr_))(cases, l0, cr)
        return cr._replace(r_est=s.r_est + 1e-12 * s.v_est)

    def limits(cr):
        out = jax.vmap(lambda c, r_: limits_kernel(robot, r_, c.sp - r_, 0.1 * r_, c.broken))(
            cases, cr.r_est)  # fmt: skip
        return cr._replace(r_est=cr.r_est + 1e-12 * out.a_max[:, None])

    def advance(cr):
        def a(case, line, r_):
            lim = ro._limits_fn(robot, case.broken, settings)
            return line_advance(line, r_, 0.1 * r_, 0.6, case.sp, lim, **ro._line_kwargs(settings))

        out = jax.vmap(a)(cases, cr.line, cr.r_est)
        return cr._replace(r_est=cr.r_est + 1e-12 * out.a_along[:, None])

    return {name: timed(f, carry) for name, f in
            (("plant substep", plant), ("sensing", sense), ("line step", advance),
             ("limits kernel", limits))}  # fmt: skip


#: Floating-point operations per sample of each part, counted from the code (adds, multiplies,
#: divisions and square roots each 1): the arithmetic floor's numerator.
FLOPS = {"plant substep": 330, "sensing": 520, "line step": 330, "limits kernel": 260}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=2048)
    parser.add_argument("--vmap", type=int, default=64)
    parser.add_argument("--loop", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default="75f60d1", help="the 0.1 commit ('' skips it)")
    parser.add_argument("--quick", action="store_true", help="small batches, no baseline")
    args = parser.parse_args()
    if args.quick:
        args.batch, args.vmap, args.loop, args.repeats, args.baseline = 256, 16, 5, 2, ""

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import jaxcable as jc
    from jaxcable.io import load_case

    case_file = ROOT / "sweeps" / "paper_case.toml"
    loaded = load_case(case_file)
    print(f"jaxcable {jc.__version__}, jax {jax.__version__}, {jax.devices()}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores")  # fmt: skip
    rows = []
    if args.baseline:
        base = _baseline(args.baseline, case_file, args.loop, args.vmap, args.repeats)
        if base:
            rows.append((f"0.1 ({args.baseline}): jitted rollout in a loop", base["compile_one"],
                         base["loop_s"], 1 / base["loop_s"]))  # fmt: skip
            rows.append(
                (
                    f"0.1 ({args.baseline}): jax.vmap over {args.vmap}",
                    base["compile_vmap"],
                    base["vmap_s"],
                    args.vmap / base["vmap_s"],
                )
            )

    exec(_STATES, globals())  # noqa: S102 - the shared state generator
    r, v = states(max(args.batch, args.vmap, args.loop))  # noqa: F821

    def case_i(i):
        return jc.FailureCase(r_fail=jnp.asarray(r[i]), v_fail=jnp.asarray(v[i]),
                              t_fail=loaded.case.t_fail, sp=loaded.case.sp,
                              broken=loaded.case.broken)  # fmt: skip

    t = time.perf_counter()
    jax.block_until_ready(jc.simulate(loaded.robot, case_i(0), loaded.settings)[1])
    compile_one = time.perf_counter() - t
    t = time.perf_counter()
    for i in range(args.loop):
        jax.block_until_ready(jc.simulate(loaded.robot, case_i(i), loaded.settings)[1])
    loop = (time.perf_counter() - t) / args.loop
    rows.append(("now: jaxcable.simulate in a loop", compile_one, loop, 1 / loop))

    n = args.vmap
    batch = jc.FailureCase(r_fail=jnp.asarray(r[:n]), v_fail=jnp.asarray(v[:n]),
                           t_fail=jnp.full(n, 0.5), sp=jnp.broadcast_to(loaded.case.sp, (n, 3)),
                           broken=jnp.full(n, 2))  # fmt: skip
    f = jax.jit(jax.vmap(lambda c: jc.simulate(loaded.robot, c, loaded.settings)[1]))
    t = time.perf_counter()
    jax.block_until_ready(f(batch))
    compile_vmap = time.perf_counter() - t
    best = float("inf")
    for _ in range(args.repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(batch))
        best = min(best, time.perf_counter() - t)
    rows.append((f"now: jax.vmap(simulate) over {n}", compile_vmap, best, n / best))

    env1 = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    cores = max(1, os.cpu_count() or 1)
    envn = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={cores}"}
    for env, label in ((env1, "1 CPU device"), (envn, f"{cores} CPU devices")):
        out = _run(_BATCH, [str(case_file), str(args.batch), str(args.repeats)], env=env, cwd=ROOT)
        rows.append((f"now: simulate_batch over {args.batch}, {label}", out["first"] -
                     out["steady"], out["steady"], out["n"] / out["steady"]))  # fmt: skip

    print("\n| path | compile s | steady s | rollouts/s |\n|---|---|---|---|")
    for name, comp, steady, rate in rows:
        print(f"| {name} | {comp:.1f} | {steady:.3f} | {rate:,.1f} |")

    parts = _parts(loaded, min(args.batch, 1024), args.repeats)
    print("\nParts of a control step, vmapped over 1024 samples (one device):\n")
    print("| part | ns per sample | flops per sample | GFLOP/s |\n|---|---|---|---|")
    for name, ns in parts.items():
        print(f"| {name} | {ns:.0f} | {FLOPS[name]} | {FLOPS[name] / ns:.2f} |")
    print("\n(compile s of the batch rows: the first call minus a steady one.)")


if __name__ == "__main__":
    main()
