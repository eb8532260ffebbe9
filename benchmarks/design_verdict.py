r"""Benchmark: does the tuner find better safe poses? (issue 15, "Done when")

Judges a finished ``jaxcable tune`` run (``--result DIR``: its ``result.json``) of a safe-pose
tuning file against

* the initial design (the paper's SPs), paired on the same held-out states (from the run's
  ``result.json``: Wilson intervals of each share, Newcombe's paired interval of the
  difference, 95 %), per cable;
* a **brute-force screen**: ``--brute`` SPs per cable (a seeded R-sequence in the same box,
  ``--brute-seed``, another seed than the tool's screen), each rolled out on the **held-out**
  states themselves: the best of them per cable is an oracle that the tool, which never sees
  the held-out states, can at best match.

The issue's criterion, per cable: the tuned SP beats the paper's by >= 3 points of held-out
clean share with a paired 95 % interval that excludes 0, and is within 2 points of the
brute-force best.

    .venv/bin/jaxcable tune sweeps/tune_safe_pose.toml --out out/tune_sp
    .venv/bin/python benchmarks/design_verdict.py --config sweeps/tune_safe_pose.toml \
        --result out/tune_sp --brute 64

Prints a Markdown table for BENCHMARKS.md and one JSON line (also ``--json PATH``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _cables(spec) -> dict[int, np.ndarray]:
    """``{cable: variable indices}`` of a safe-pose design (one cable included)."""
    from jaxcable.design.screen import sp_groups

    groups = sp_groups(spec.space)
    if not groups:
        raise SystemExit(f"{list(spec.space.names)}: this benchmark judges safe-pose designs only")
    return groups


def _held_out_key(spec) -> list:
    """What identifies the held-out states and the boxes (for --brute-from)."""
    st = spec.held_out.states
    return [
        int(st.n),
        float(np.asarray(st.r_fail, float).sum()),
        float(np.asarray(st.v_fail, float).sum()),
        spec.space.lower.tolist(),
        spec.space.upper.tolist(),
    ]


def brute_force(spec, count: int, seed: int, chunk: int) -> dict:
    """Each cable's ``count`` R-sequence SPs on the held-out states: per cable, the table
    of held-out verdicts and the best (the initial SPs elsewhere)."""
    from jaxcable.design.screen import candidates, ranking, repair_per_cable
    from jaxcable.design.tune import verdict_metrics, verdicts

    cables = _cables(spec)
    xs = candidates(spec.space, count, seed)[1:]  # row 0 is the initial design
    designs, reasons = repair_per_cable(spec, xs, cables)
    ok = {b: np.array([r is None for r in reasons[b]]) for b in cables}
    run = np.flatnonzero(np.any(np.stack(list(ok.values())), axis=0))
    t0 = time.perf_counter()
    vs = verdicts(spec, designs[run], study=spec.held_out, chunk_states=chunk)
    seconds = time.perf_counter() - t0
    broken = np.asarray(spec.held_out.states.broken)
    out = {"seconds": seconds, "rollouts": int(len(run) * spec.held_out.states.n), "cables": {}}
    for b, idx in cables.items():
        rows: list = [None] * len(xs)
        for k, i in enumerate(run):
            if ok[b][i]:
                v = vs[k]
                rows[i] = verdict_metrics(v._replace(simulated=v.simulated & (broken == b)))
        best = ranking(rows)[0]
        out["cables"][b + 1] = {
            "admissible": int(ok[b].sum()),
            "best": rows[best],
            "best_sp": xs[best][idx].tolist(),
            "shares": [None if r is None else r["clean_share"] for r in rows],
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "sweeps" / "tune_safe_pose.toml"))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--result", required=True, help="a finished `jaxcable tune` run's folder")
    p.add_argument("--brute", type=int, default=64, help="brute-force SPs per cable")
    p.add_argument("--brute-seed", type=int, default=1)
    p.add_argument("--chunk", type=int, default=1024, help="rollouts per batch")
    p.add_argument("--json", default=None)
    p.add_argument(
        "--brute-from",
        default=None,
        help="reuse the brute-force table of an earlier --json of this benchmark (the same "
        "config, held-out states, boxes, --brute and --brute-seed: checked)",
    )
    args = p.parse_args()
    jax.config.update("jax_enable_x64", True)
    from jaxcable.io.design_file import load_tune

    spec = load_tune(args.config, args.overrides)
    result = json.loads((Path(args.result) / "result.json").read_text())
    if result["variables"] != list(spec.space.names):
        raise SystemExit(f"{args.result}: a run of other variables {result['variables']}")
    held = result["held_out"]
    per = held.get("per_cable") or {str(b + 1): held["paired"] for b in _cables(spec)}
    if args.brute_from:
        prev = json.loads(Path(args.brute_from).read_text())
        same = {
            "config": args.config,
            "overrides": args.overrides,
            "brute_count": args.brute,
            "brute_seed": args.brute_seed,
            "held_out": _held_out_key(spec),
        }
        if {k: prev.get(k) for k in same} != same:
            raise SystemExit(f"{args.brute_from}: another brute force ({same} expected)")
        bf = {**prev["brute"], "cables": {int(k): v for k, v in prev["brute_cables"].items()}}
    else:
        bf = brute_force(spec, args.brute, args.brute_seed, args.chunk)
    rows, met = [], True
    for cable, pc in per.items():
        b = bf["cables"][int(cable)]
        init, fin = pc["initial"], pc["final"]
        d, lo, hi = pc["difference"], *pc["difference_ci95"]
        gap = fin["clean_share"] - b["best"]["clean_share"]
        ok = d >= 0.03 and lo > 0 and gap >= -0.02
        met &= ok
        rows.append(
            {
                "cable": int(cable),
                "states": pc["states"],
                "initial": init["clean_share"],
                "initial_ci95": init["clean_share_ci95"],
                "tuned": fin["clean_share"],
                "tuned_ci95": fin["clean_share_ci95"],
                "tuned_sp": result["params_final"]["sp"][cable],
                "difference": d,
                "difference_ci95": [lo, hi],
                "p95_initial_s": init["recovery_time_p95_s"],
                "p95_tuned_s": fin["recovery_time_p95_s"],
                "brute_best": b["best"]["clean_share"],
                "brute_best_sp": b["best_sp"],
                "brute_admissible": b["admissible"],
                "gap_to_brute": gap,
                "met": ok,
            }
        )

    def pct(x):
        return f"{100 * x:.1f}"

    print(
        f"\n`{Path(args.config).name}`, run in {result['seconds']:.0f} s; brute force "
        f"{args.brute} SPs per cable (seed {args.brute_seed}) on the held-out states, "
        f"{bf['rollouts']} rollouts in {bf['seconds']:.0f} s"
        + (f" (read from {args.brute_from})" if args.brute_from else "")
        + "\n"
    )
    print(
        "| cable | held-out states | paper's SP | tuned SP | tuned - paper (paired) | "
        "p95 paper / tuned [s] | brute-force best (held-out) | tuned - best | met |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['cable']} | {r['states']} | {pct(r['initial'])} % "
            f"[{pct(r['initial_ci95'][0])}, {pct(r['initial_ci95'][1])}] | "
            f"{pct(r['tuned'])} % [{pct(r['tuned_ci95'][0])}, {pct(r['tuned_ci95'][1])}] at "
            f"{np.round(r['tuned_sp'], 3).tolist()} | {100 * r['difference']:+.1f} "
            f"[{100 * r['difference_ci95'][0]:+.1f}, {100 * r['difference_ci95'][1]:+.1f}] | "
            f"{r['p95_initial_s']:.3f} / {r['p95_tuned_s']:.3f} | {pct(r['brute_best'])} % at "
            f"{np.round(r['brute_best_sp'], 3).tolist()} ({r['brute_admissible']} admissible) | "
            f"{100 * r['gap_to_brute']:+.1f} | {'yes' if r['met'] else 'no'} |"
        )
    out = {
        "benchmark": "design_verdict",
        "config": args.config,
        "overrides": args.overrides,
        "result": str(args.result),
        "tune_seconds": result["seconds"],
        "chosen": result["chosen"],
        "brute": {k: v for k, v in bf.items() if k != "cables"},
        "brute_cables": {str(k): v for k, v in bf["cables"].items()},
        "brute_count": args.brute,
        "brute_seed": args.brute_seed,
        "held_out": _held_out_key(spec),
        "rows": rows,
        "met": bool(met),
        "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}",
    }
    print(json.dumps(out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
