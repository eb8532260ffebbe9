r"""Rollouts per second of `simulate_batch` for one tree (the importable `jaxcable`), to compare
releases in one run: run it once per tree, one after the other, e.g.

    git worktree add /tmp/v02 8043bf6
    PYTHONPATH=/tmp/v02 .venv/bin/python benchmarks/rollout_rate.py 2048
    .venv/bin/python benchmarks/rollout_rate.py 2048

2048 seeded random failure states of cable 3 (positions in the frame, 0-1 m/s, failure at
0.5 s), the paper case's strategy; first call (compile + run) and steady (best of 2) apart.
"""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxcable as jc  # noqa: E402
from jaxcable.recovery.rollout import simulate_batch  # noqa: E402

cf = jc.load_case(
    str(__import__("pathlib").Path(__file__).resolve().parent.parent / "sweeps" / "paper_case.toml")
)
rng = np.random.default_rng(0)
n = int(sys.argv[1])
r = np.stack([rng.uniform(0.3, 2.1, n), rng.uniform(0.3, 1.3, n), rng.uniform(0.2, 0.6, n)], 1)
d = rng.normal(size=(n, 3))
d /= np.linalg.norm(d, axis=1, keepdims=True)
v = d * rng.uniform(0, 1, (n, 1))
cases = jc.FailureCase(
    r_fail=jnp.asarray(r),
    v_fail=jnp.asarray(v),
    t_fail=jnp.full(n, 0.5),
    sp=jnp.tile(jnp.asarray(cf.case.sp), (n, 1)),
    broken=jnp.full(n, 2, jnp.int32),
)
t = time.perf_counter()
jax.block_until_ready(simulate_batch(cf.robot, cases, cf.settings))
c = time.perf_counter() - t
best = 1e9
for _ in range(2):
    t = time.perf_counter()
    jax.block_until_ready(simulate_batch(cf.robot, cases, cf.settings))
    best = min(best, time.perf_counter() - t)
print(
    json.dumps(
        {
            "tree": jc.__file__,
            "first_s": round(c, 2),
            "steady_s": round(best, 3),
            "rollouts_per_s": round(n / best, 1),
        }
    )
)
