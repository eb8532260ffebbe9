r"""Rollouts per second for robots with 4 and 8 cables, one or two broken, in one run (issue 17).

* 4 cables: the paper robot and case (`sweeps/paper_case.toml`'s strategy), cable 3 broken,
  seeded random failure states in its frame (0-1 m/s, failure at 0.5 s);
* 8 cables: a 2 m cube frame (anchors at the corners; `tests/layouts.py`'s `cube_robot`, with
  tau_max = 40 N), the paper's motors, cable 1 broken, states in the inner 1 m cube, SP at the
  centre; the tension distribution and the connecting LP of `jaxcable.recovery.redundant`;
* the same 8 cables in the two-failure program (``FailureCase.broken2``: the limits over a
  mask of the broken cables): cable 1 alone (``broken2 = -1``, the same states as the row
  above: what the mask costs) and cables 1 and 6 at once (6 live, the pair's SP: the
  barycentre of its bounded residual slice at z = 1 m).

Both 2 s at 1 kHz with 4 plant substeps, one CPU device; compile (first call minus a steady
one) apart, steady = best of ``--repeats``.

    .venv/bin/python benchmarks/robots.py --states 512
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxcable as jc  # noqa: E402
from jaxcable.limits.workspace import slice_barycentre  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def cube_robot(tau_max: float = 40.0):
    corners = np.array([[x, y, z] for z in (0.0, 2.0) for y in (0.0, 2.0) for x in (0.0, 2.0)])
    return jc.paper_robot(anchors=corners, tau_max=tau_max)


def _states(rng, n, lo, hi):
    r = rng.uniform(lo, hi, (n, 3))
    d = rng.normal(size=(n, 3))
    v = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, 1, (n, 1))
    return r, v


def _time(robot, cases, settings, repeats):
    t = time.perf_counter()
    s = jax.block_until_ready(jc.simulate_batch(robot, cases, settings, devices=jax.devices()[:1]))
    first = time.perf_counter() - t
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(jc.simulate_batch(robot, cases, settings, devices=jax.devices()[:1]))
        best = min(best, time.perf_counter() - t)
    return first - best, best, s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    n = args.states
    rng = np.random.default_rng(0)
    paper = jc.load_case(str(ROOT / "sweeps" / "paper_case.toml"))
    cube = cube_robot()
    sp_pair = slice_barycentre(cube, 1.0, np.isin(np.arange(8), [0, 5]), bounded=True)
    rows = []
    box8 = ([0.5, 0.5, 0.5], [1.5, 1.5, 1.5])
    for name, robot, settings, box, sp, broken, broken2 in (
        ("4 cables (paper), 3 live", paper.robot, paper.settings,
         ([0.3, 0.3, 0.2], [2.1, 1.3, 0.6]), np.asarray(paper.case.sp), 2, None),
        ("8 cables (2 m cube), 7 live", cube, jc.recovery.Settings(duration=2.0),
         box8, np.array([1.0, 1.0, 1.0]), 0, None),
        ("8 cables, 7 live, two-failure program", cube, jc.recovery.Settings(duration=2.0),
         box8, np.array([1.0, 1.0, 1.0]), 0, -1),
        ("8 cables, cables 1 and 6 at once, 6 live", cube, jc.recovery.Settings(duration=2.0),
         box8, sp_pair, 0, 5),
    ):  # fmt: skip
        if broken2 != -1:  # the row after the single failure: the same states
            r, v = _states(rng, n, *box)
        two = broken2 is not None
        cases = jc.FailureCase(
            r_fail=jnp.asarray(r),
            v_fail=jnp.asarray(v),
            t_fail=jnp.full(n, 0.5),
            sp=jnp.tile(jnp.asarray(sp), (n, 1)),
            broken=jnp.full(n, broken, jnp.int32),
            broken2=jnp.full(n, broken2, jnp.int32) if two else None,
        )
        compile_s, steady, s = _time(robot, cases, settings, args.repeats)
        rows.append(
            {
                "robot": name,
                "compile_s": round(compile_s, 1),
                "steady_s": round(steady, 3),
                "rollouts_per_s": round(n / steady, 1),
                "clean": round(float(np.mean(np.asarray(s.clean))), 3),
                "reached_sp": round(float(np.mean(np.asarray(s.reached_sp))), 3),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    print(f"\n{n} states, one CPU device, jax {jax.__version__}\n")
    print(
        "| robot | compile s | steady s | rollouts/s | clean | reached SP |\n"
        "|---|---|---|---|---|---|"
    )
    for x in rows:
        print(
            f"| {x['robot']} | {x['compile_s']} | {x['steady_s']} | {x['rollouts_per_s']} "
            f"| {x['clean']} | {x['reached_sp']} |"
        )


if __name__ == "__main__":
    main()
