r"""Benchmark: failure studies in float32 against float64, speed and error, in one run.

``sweeps/failure_study_small.toml`` (``--count`` states, default its 48, x its 3 planning
variants) through the study engine in memory (:func:`jaxcable.studies.engine.compute`, the
code a store's chunks run), once per dtype (``dtype="float64"`` and ``"float32"``):

* **speed**: rollouts/s of the whole study, the first call (compilation included) apart from
  the steady calls (the best of ``--repeats``), one chunk of ``--count`` states per variant;
* **error of float32**: per planning variant, the share of states whose verdict flags
  (``clean``, ``reached_sp``, ``limits_violated``, ``connect_timeout``) and counts
  (``replans``, ``scenario``, ``first_violation_phase``) differ, and the max and
  median absolute difference of the main metrics (where both are finite; ``nan≠`` counts the
  states finite in one dtype only).

    .venv/bin/python benchmarks/float32.py               # ~2.5 minutes on a 2-core machine
    .venv/bin/python benchmarks/float32.py --count 480   # more states
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLAGS = ("clean", "reached_sp", "limits_violated", "connect_timeout")
COUNTS = ("replans", "scenario", "first_violation_phase")
METRICS = (
    "recovery_time_s",
    "final_position_error_m",
    "max_torque_demand_Nm",
    "min_live_tension_N",
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=48, help="failure states (default 48)")
    ap.add_argument("--repeats", type=int, default=3, help="steady calls per dtype (best kept)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # as the command line: float64 available
    import numpy as np

    from jaxcable.io.study_file import load_study
    from jaxcable.studies.engine import compute

    spec = load_study(
        ROOT / "sweeps" / "failure_study_small.toml", [f"states.count={args.count}"]
    ).spec
    n_rollouts = spec.states.n * len(spec.planning)
    devices = jax.local_devices()
    print(
        f"{spec.name}: {spec.states.n} states x {len(spec.planning)} variants = {n_rollouts} "
        f"rollouts; {len(devices)} {devices[0].platform} device(s), "
        f"{platform.processor() or platform.machine()}"
    )
    results, speed = {}, {}
    for dtype in ("float64", "float32"):
        s = dataclasses.replace(spec, dtype=dtype)
        t0 = time.perf_counter()
        ds = compute(s, chunk_states=spec.states.n)
        first = time.perf_counter() - t0
        steady = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            compute(s, chunk_states=spec.states.n)
            steady.append(time.perf_counter() - t0)
        best = min(steady)
        speed[dtype] = {
            "first_call_s": first,
            "steady_s": best,
            "rollouts_per_s": n_rollouts / best,
        }
        results[dtype] = ds
        print(
            f"{dtype}: first call {first:.1f} s (compilation included), steady {best:.3f} s "
            f"= {n_rollouts / best:,.0f} rollouts/s (best of {args.repeats})"
        )
    print(
        f"float32 / float64 steady rollouts/s: "
        f"{speed['float32']['rollouts_per_s'] / speed['float64']['rollouts_per_s']:.2f}"
    )
    a, b = results["float32"], results["float64"]
    error = {}
    for planning in spec.planning:
        x, y = a.sel(planning=planning), b.sel(planning=planning)
        row = {"flags_differ": {}, "metrics": {}}
        n = int(y.simulated.sum())
        for f in (*FLAGS, *COUNTS):
            row["flags_differ"][f] = int((x[f].values != y[f].values).sum()) / n
        for m in METRICS:
            u, v = x[m].values.astype(float), y[m].values
            both = np.isfinite(u) & np.isfinite(v)
            d = np.abs(u - v)[both]
            worst = int(np.flatnonzero(both)[np.argmax(d)]) if d.size else -1
            row["metrics"][m] = {
                "max": float(d.max()) if d.size else float("nan"),
                "max_at_state": worst,
                "median": float(np.median(d)) if d.size else float("nan"),
                "nan_mismatch": int((np.isfinite(u) != np.isfinite(v)).sum()),
            }
        error[planning] = row
        flags = ", ".join(f"{f} {100 * s:.1f} %" for f, s in row["flags_differ"].items())
        print(f"{planning} ({n} states): differ: {flags}")
        for m, e in row["metrics"].items():
            print(
                f"  {m:24s} |f32 - f64| max {e['max']:.3g}, median {e['median']:.3g}, "
                f"nan≠ {e['nan_mismatch']} (max at state {e['max_at_state']})"
            )
    out = {
        "states": spec.states.n,
        "variants": list(spec.planning),
        "devices": f"{len(devices)} {devices[0].platform}",
        "speed": speed,
        "error": error,
    }
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
