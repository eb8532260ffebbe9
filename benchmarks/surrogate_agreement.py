r"""Benchmark: does the tuning objective agree with the verdict? (issue 15, item 1)

Over the safe poses of a screen (the initial SP and ``--designs`` R-sequence SPs in the tuning
file's box; those outside the residual static workspace dropped), each judged by full
rollouts of the training states and of the held-out states, the rank correlation (Spearman)
across designs between the **held-out clean share** and

* the training clean share itself (the screen's criterion: the ceiling);
* the clean-share surrogate (:func:`jaxcable.design.objectives.soft_clean`) on the training
  states at each ``--temperatures`` (minus it is what ``kind = "clean"`` minimises);
* minus the smooth recovery cost (:mod:`jaxcable.design.objectives`, ``kind = "cost"``, with
  the tuning file's weights, or the defaults with ``robust = 1``).

    .venv/bin/python benchmarks/surrogate_agreement.py --designs 64 --states 512

Prints a Markdown table and one JSON line (also ``--json PATH``). Cost: 2 x designs x states
rollouts (64 designs x 512 states: ~4 min on this 2-core machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def spearman(a, b) -> float:
    """Spearman's rank correlation (average ranks for ties)."""

    def ranks(x):
        x = np.asarray(x, float)
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        for v in np.unique(x):  # ties: the mean rank
            r[x == v] = r[x == v].mean()
        return r

    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "sweeps" / "tune_safe_pose.toml"))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--designs", type=int, default=64)
    p.add_argument("--seed", type=int, default=0, help="the candidates' R-sequence seed")
    p.add_argument("--states", type=int, default=None, help="training and held-out count")
    p.add_argument("--temperatures", default="0.003,0.01,0.03,0.1")
    p.add_argument("--chunk", type=int, default=1024)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxcable.design.objectives import CostWeights, aggregate, soft_clean, state_costs
    from jaxcable.design.screen import candidates
    from jaxcable.design.tune import admissible, design_study
    from jaxcable.io.design_file import load_tune
    from jaxcable.recovery.metrics import SUMMARY_FIELDS, Summary
    from jaxcable.studies.engine import compute

    overrides = list(args.overrides)
    if args.states:
        overrides += [f"states.count={args.states}", f"held_out.count={args.states}"]
    spec = load_tune(args.config, overrides)
    weights = spec.weights if spec.kind == "cost" else CostWeights(robust=1.0)
    temps = [float(t) for t in args.temperatures.split(",")]
    xs = candidates(spec.space, args.designs, args.seed)
    xs = xs[[admissible(spec, x) is None for x in xs]]
    t0 = time.perf_counter()

    def summaries(study):
        """Per design, the rollouts' summaries of the simulated states (NumPy)."""
        ds_ = [design_study(spec, x, study) for x in xs]
        n = study.states.n
        states = dataclasses.replace(
            study.states.take(np.tile(np.arange(n), len(xs))),
            sp=np.concatenate([np.asarray(s.states.sp) for s in ds_]),
        )
        ds = compute(dataclasses.replace(ds_[0], states=states), args.chunk).isel(planning=0)
        sim = np.asarray(ds.simulated, bool).reshape(len(xs), n)
        out = []
        for k in range(len(xs)):
            rows = {
                f: np.asarray(ds[f]).reshape(len(xs), n, *ds[f].shape[1:])[k][sim[k]]
                for f in SUMMARY_FIELDS
            }
            out.append(Summary(**{f: jnp.asarray(v) for f, v in rows.items()}))
        return out

    train, held = summaries(spec.training), summaries(spec.held_out)
    seconds = time.perf_counter() - t0
    held_clean = [float(np.mean(s.clean)) for s in held]
    scores = {"training clean share": [float(np.mean(s.clean)) for s in train]}
    for t in temps:
        scores[f"surrogate, T = {t:g}"] = [float(np.mean(soft_clean(s, t))) for s in train]
    scores["minus the smooth cost"] = [
        -float(aggregate(state_costs(s, weights), weights)) for s in train
    ]
    corr = {k: spearman(v, held_clean) for k, v in scores.items()}
    print(
        f"\n{len(xs)} admissible SPs of `{Path(args.config).name}`'s box, "
        f"{spec.training.states.n} training and {spec.held_out.states.n} held-out states each "
        f"({2 * len(xs) * spec.training.states.n} rollouts, {seconds:.0f} s)\n"
    )
    print("| training score | Spearman with the held-out clean share |")
    print("|---|---|")
    for k, v in corr.items():
        print(f"| {k} | {v:.3f} |")
    out = {
        "benchmark": "surrogate_agreement",
        "config": args.config,
        "overrides": overrides,
        "designs": len(xs),
        "x": xs.tolist(),
        "held_out_clean_share": held_clean,
        "scores": scores,
        "spearman": corr,
        "seconds": seconds,
        "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}",
    }
    print(json.dumps(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
