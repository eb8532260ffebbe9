r"""Benchmark: one gradient of the smooth recovery objective over 256 failure states
(``sweeps/tune_safe_pose.toml``'s objective: the SP of cable 3, 3 variables, 2 s rollouts at
1 kHz with 4 plant substeps), by forward mode (``jax.jacfwd`` through the batch rollout)
against central finite differences (2 x 3 batch rollouts of the same jitted objective), in
one run. Compile times apart (the first call); steady times the best of ``--repeats``.

    .venv/bin/python benchmarks/design.py            # ~3 minutes on a 2-core machine
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _timed(f, *args, repeats=3):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return first - best, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()

    from jaxcable.design import objective, value_and_grad
    from jaxcable.io.design_file import load_tune

    spec = load_tune(ROOT / "sweeps" / "tune_safe_pose.toml", [f"states.count={args.states}"])
    n = int(spec.training.states.in_workspace.sum())
    x = jnp.asarray(spec.space.initial)
    vg = value_and_grad(spec)
    f = jax.jit(lambda x: objective(spec, x)[0])
    c_grad, t_grad = _timed(vg, x, repeats=args.repeats)
    c_f, t_f = _timed(f, x, repeats=args.repeats)
    h = 1e-6

    def fd(x):
        return jnp.stack(
            [(f(x.at[j].add(h)) - f(x.at[j].add(-h))) / (2 * h) for j in range(x.shape[0])]
        )

    _, t_fd = _timed(fd, x, repeats=args.repeats)
    g = np.asarray(vg(x)[1])
    g_fd = np.asarray(fd(x))
    print(
        f"jaxcable design benchmark: {platform.processor() or platform.machine()}, "
        f"{jax.devices()}, jax {jax.__version__}"
    )
    print(f"{n} failure states, {x.shape[0]} design variables, 2 s rollouts (2,000 steps)\n")
    print("| what | compile s | steady s | x one objective |\n|---|---|---|---|")
    print(f"| objective (batch rollout) | {c_f:.1f} | {t_f:.2f} | 1.0 |")
    print(
        f"| gradient, forward mode (value included) | {c_grad:.1f} | {t_grad:.2f} | "
        f"{t_grad / t_f:.1f} |"
    )
    print(
        f"| gradient, central FD ({2 * x.shape[0]} objectives) | (as the objective) | "
        f"{t_fd:.2f} | {t_fd / t_f:.1f} |"
    )
    rel = np.abs(g - g_fd) / np.maximum(np.abs(g_fd), 1e-12)
    print(
        f"\nforward mode {np.round(g, 6).tolist()}, FD {np.round(g_fd, 6).tolist()} "
        f"(largest relative difference {rel.max():.1e})"
    )


if __name__ == "__main__":
    main()
