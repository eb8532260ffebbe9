r"""Benchmark: is the tuning objective's gradient useful at the optimiser's step? (issue 15)

``jaxcable tune sweeps/tune_safe_pose.toml`` minimises the smooth recovery cost
(:func:`jaxcable.design.tune.objective`: batch rollouts of the training states, the SP of
cable 3, 3 variables in a box) by L-BFGS-B with the exact forward-mode gradient
(:func:`jaxcable.design.tune.value_and_grad`). The objective is piecewise smooth: it jumps at
rollout events (phase switches at control steps, replans, active sets), so its exact
derivative need not describe how it changes over the steps the optimiser takes.

This script measures that, at the file's initial design and at ``--designs`` random
admissible designs (seeded numpy, drawn in the design box shrunk by ``--margin`` of each
width so that every perturbed point stays inside it; admissible: :func:`admissible`, the SP in
the frame and in the residual static workspace):

* the AD gradient (the tool's own jitted ``value_and_grad``) and central finite differences
  with step ``h_j = s * (upper_j - lower_j)`` for ``s`` in ``--steps`` (default 1e-6, 1e-3,
  1e-2), one variable at a time, of the same objective jitted once (``jax.jit`` of
  ``objective(spec, x)[0]``, the function ``value_and_grad`` differentiates; its value is
  checked against ``value_and_grad``'s);
* per design and step: cosine(AD, FD) and ``|AD| / |FD|`` in the optimiser's coordinates
  (the box scaled to [0, 1]: ``g * (upper - lower)``, what L-BFGS-B sees) and in raw units
  (JSON), and the FD gradient itself;
* the issue's criterion: cosine >= 0.95 and the norm ratio in [0.8, 1.25] at s = 1e-3 and
  1e-2, at >= 5 random designs;
* timings: compile (first call less steady) apart from steady (best of ``--repeats``) for the
  objective and the gradient; one gradient's cost in objectives;
* optionally (``--smooth K``, default 4; 0 skips it) the same at a randomized-smoothed
  objective ``F(x) = mean_k J(x + sigma * (upper - lower) * w_k)`` with common random numbers
  ``w_k ~ N(0, I)`` (the same ``w`` for every design and every FD point), ``sigma =
  --sigma`` (1e-2); its "AD gradient" the mean of the tool's gradients at the K points, its
  FD at the steps ``--smooth-steps`` (1e-3, 1e-2);
* optionally (``--profile P``, default 0) ``J`` along each variable at ``P`` points over
  +-1e-2 of the box around the initial design, against AD's first-order prediction (the
  jumps).

It prints a Markdown table for BENCHMARKS.md and one JSON line with everything (also written
to ``--json PATH``).

    nice -n 19 .venv/bin/python benchmarks/gradient_usefulness.py --designs 8 --profile 21
    nice -n 19 .venv/bin/python benchmarks/gradient_usefulness.py --states 16 --smooth 0  # quick

Cost: 1 objective + 1 gradient compile, then per design 1 gradient and ``6 * len(steps)``
objectives, plus ``K`` gradients and ``6 K * len(smooth_steps)`` objectives for the smoothed
objective, and ``3 P`` objectives for the profile. The first command above (the file's 64
training states, 8 random designs, K = 4, P = 21) took 497 s on a loaded 2-core CPU machine
(compile 87 s + 30 s; steady objective 0.29 s, gradient 2.2 s), ~10 s per design unsmoothed
and ~30 s smoothed.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
COS_MIN, RATIO_LO, RATIO_HI = 0.95, 0.8, 1.25
CRITERION_STEPS = (1e-3, 1e-2)


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _timed(f, x, repeats: int) -> tuple[float, float]:
    """(compile s, steady s): the first call less the best of ``repeats`` later calls."""
    t0 = time.perf_counter()
    jax.block_until_ready(f(x))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        best = min(best, time.perf_counter() - t0)
    return first - best, best


def _compare(ad: np.ndarray, fd: np.ndarray) -> dict:
    """Cosine and norm ratio |AD| / |FD| of two gradients."""
    na, nf = float(np.linalg.norm(ad)), float(np.linalg.norm(fd))
    cos = float(ad @ fd / (na * nf)) if na > 0 and nf > 0 else float("nan")
    ratio = na / nf if nf > 0 else float("inf")
    ok = bool(np.isfinite(cos) and cos >= COS_MIN and RATIO_LO <= ratio <= RATIO_HI)
    return {"cos": cos, "ratio": ratio, "ok": ok}


def _fd(f, x: np.ndarray, scale: np.ndarray, s: float) -> tuple[np.ndarray, list]:
    """Central FD of ``f`` at ``x``, step ``s * scale_j`` per variable; also the values."""
    g, vals = np.zeros(x.size), []
    for j in range(x.size):
        h = s * scale[j]
        e = np.zeros(x.size)
        e[j] = h
        fp, fm = float(f(jnp.asarray(x + e))), float(f(jnp.asarray(x - e)))
        g[j] = (fp - fm) / (2 * h)
        vals.append([fm, fp])
    return g, vals


def _draw(spec, admissible, count: int, seed: int, margin: float, tries: int = 1000):
    """``count`` admissible designs in the box shrunk by ``margin`` of each width, and the
    number of draws refused."""
    rng = np.random.default_rng(seed)
    lo, sc = spec.space.lower, spec.space.scale
    out, refused = [], 0
    while len(out) < count and refused + len(out) < tries:
        x = lo + sc * rng.uniform(margin, 1.0 - margin, size=lo.size)
        if admissible(spec, x) is None:
            out.append(x)
        else:
            refused += 1
    return out, refused


def _fmt(v) -> str:
    return "[" + ", ".join(f"{float(a):.4g}" for a in v) + "]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "sweeps" / "tune_safe_pose.toml"))
    p.add_argument("--states", type=int, default=None, help="states.count (default: the file's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--designs", type=int, default=5, help="random admissible designs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--margin", type=float, default=0.03, help="box share kept clear at edges")
    p.add_argument("--steps", default="1e-6,1e-3,1e-2", help="FD steps, shares of the box")
    p.add_argument("--smooth", type=int, default=4, help="K of the smoothed objective; 0: skip")
    p.add_argument("--sigma", type=float, default=1e-2, help="smoothing, share of the box")
    p.add_argument("--smooth-steps", default="1e-3,1e-2")
    p.add_argument("--profile", type=int, default=0, help="points of J along each variable")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", default=None, help="also write the JSON here")
    args = p.parse_args()
    t_start = time.perf_counter()

    from jaxcable.design.objectives import sp_tension_margin
    from jaxcable.design.tune import admissible, objective, value_and_grad
    from jaxcable.io.design_file import load_tune

    overrides = list(args.overrides)
    if args.states is not None:
        overrides.append(f"states.count={args.states}")
    spec = load_tune(args.config, overrides)  # as `jaxcable tune` loads it
    space = spec.space
    lo, sc = space.lower, space.scale
    names = list(space.names)
    n_sim = int(np.asarray(spec.training.states.in_workspace).sum())
    steps = [float(s) for s in args.steps.split(",")]
    smooth_steps = [float(s) for s in args.smooth_steps.split(",")]

    vg = value_and_grad(spec)  # the tool's jitted (J, dJ/dx), forward mode
    f = jax.jit(lambda x: objective(spec, x)[0])  # the function vg differentiates, jitted once

    def penalty(x):  # the SP penalty term of objective() (no rollout), and the margins [N]
        settings0 = spec.training.settings_at(spec.planning, {})
        robot, _, sp = space.apply(x, spec.training.robot, settings0, spec.training.sp)
        margins = jnp.stack([sp_tension_margin(robot, q, b) for b, q in sorted(sp.items())])
        return spec.sp_weight * jnp.sum(jnp.maximum(spec.sp_margin_N - margins, 0.0) ** 2), margins

    pen = jax.jit(lambda x: penalty(x)[0])
    pen_margins = jax.jit(lambda x: penalty(x)[1])
    pen_grad = jax.jit(jax.jacfwd(lambda x: penalty(x)[0]))

    x0 = np.asarray(space.initial, float)
    _say(f"{spec.name}: {n_sim} training states, {len(names)} variables {names}; compiling")
    c_grad, t_grad = _timed(vg, jnp.asarray(x0), args.repeats)
    c_f, t_f = _timed(f, jnp.asarray(x0), args.repeats)
    _say(
        f"compile: gradient {c_grad:.1f} s, objective {c_f:.1f} s; steady {t_grad:.2f} / {t_f:.2f}"
    )

    rand, refused = _draw(spec, admissible, args.designs, args.seed, args.margin)
    designs = [("initial", x0)] + [(f"random {i + 1}", x) for i, x in enumerate(rand)]

    rows = []
    for label, x in designs:
        t0 = time.perf_counter()
        value, grad = vg(jnp.asarray(x))
        value, ad = float(value), np.asarray(grad, float)
        f_x = float(f(jnp.asarray(x)))
        row = {
            "design": label,
            "x": x.tolist(),
            "admissible": admissible(spec, x) is None,
            "value": value,
            "value_objective_minus_vg": f_x - value,
            "ad": ad.tolist(),
            "ad_scaled": (ad * sc).tolist(),
            "fd": {},
        }
        # J = SP penalty + the rest (the recovery cost; size 0 for SP variables)
        ad_pen = np.asarray(pen_grad(jnp.asarray(x)), float)
        row["sp_penalty"] = float(pen(jnp.asarray(x)))
        row["sp_margin_N"] = np.asarray(pen_margins(jnp.asarray(x)), float).tolist()
        row["ad_penalty_scaled"] = (ad_pen * sc).tolist()
        row["ad_rest_scaled"] = ((ad - ad_pen) * sc).tolist()
        for s in steps:
            g, vals = _fd(f, x, sc, s)
            g_pen, _ = _fd(pen, x, sc, s)
            row["fd"][repr(s)] = {
                "grad": g.tolist(),
                "grad_scaled": (g * sc).tolist(),
                "values": vals,
                "scaled": _compare(ad * sc, g * sc),
                "raw": _compare(ad, g),
                "penalty_grad_scaled": (g_pen * sc).tolist(),
                "rest_grad_scaled": ((g - g_pen) * sc).tolist(),
                "penalty_scaled": _compare(ad_pen * sc, g_pen * sc),
                "rest_scaled": _compare((ad - ad_pen) * sc, (g - g_pen) * sc),
            }
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        _say(
            f"{label}: J {value:.6g}, AD*scale {_fmt(ad * sc)}; "
            + "; ".join(
                f"s={s:g} cos {row['fd'][repr(s)]['scaled']['cos']:.3f} ratio "
                f"{row['fd'][repr(s)]['scaled']['ratio']:.3f}"
                for s in steps
            )
            + f" ({row['seconds']:.0f} s)"
        )

    smoothed = None
    if args.smooth > 0:
        w = np.random.default_rng(args.seed + 1).standard_normal((args.smooth, len(names)))
        shifts = args.sigma * sc * w

        def F(x):  # the smoothed objective, common random numbers
            return float(np.mean([float(f(jnp.asarray(np.asarray(x) + d))) for d in shifts]))

        smoothed = {"K": args.smooth, "sigma": args.sigma, "w": w.tolist(), "rows": []}
        for label, x in designs:
            t0 = time.perf_counter()
            gs = [np.asarray(vg(jnp.asarray(x + d))[1], float) for d in shifts]
            ad = np.mean(gs, axis=0)
            r = {"design": label, "ad": ad.tolist(), "ad_scaled": (ad * sc).tolist(), "fd": {}}
            for s in smooth_steps:
                g, _ = _fd(F, x, sc, s)
                r["fd"][repr(s)] = {
                    "grad": g.tolist(),
                    "grad_scaled": (g * sc).tolist(),
                    "scaled": _compare(ad * sc, g * sc),
                    "raw": _compare(ad, g),
                }
            r["seconds"] = time.perf_counter() - t0
            smoothed["rows"].append(r)
            _say(
                f"smoothed {label}: AD*scale {_fmt(ad * sc)}; "
                + "; ".join(
                    f"s={s:g} cos {r['fd'][repr(s)]['scaled']['cos']:.3f} ratio "
                    f"{r['fd'][repr(s)]['scaled']['ratio']:.3f}"
                    for s in smooth_steps
                )
                + f" ({r['seconds']:.0f} s)"
            )

    profile = None
    if args.profile > 1:
        ts = np.linspace(-1e-2, 1e-2, args.profile)
        j0, g0 = rows[0]["value"], np.asarray(rows[0]["ad"])
        profile = {"t": ts.tolist(), "vars": {}}
        for j, name in enumerate(names):
            vals = []
            for t in ts:
                e = np.zeros(len(names))
                e[j] = t * sc[j]
                vals.append(float(f(jnp.asarray(x0 + e))))
            pred = j0 + g0[j] * ts * sc[j]
            profile["vars"][name] = {"J": vals, "J_minus_linear": (np.array(vals) - pred).tolist()}
            _say(f"profile {name}: J - (J0 + AD t) = {_fmt(np.array(vals) - pred)}")

    def summary(rs, key_steps, random_only=True):
        out = {}
        pool = [r for r in rs if not (random_only and r["design"] == "initial")]
        for s in key_steps:
            oks = [r["fd"][repr(s)]["scaled"]["ok"] for r in pool]
            oks_raw = [r["fd"][repr(s)]["raw"]["ok"] for r in pool]
            out[repr(s)] = {
                "meet": int(sum(oks)),
                "meet_raw_units": int(sum(oks_raw)),
                "of": len(pool),
                "cos_min": min(r["fd"][repr(s)]["scaled"]["cos"] for r in pool),
                "cos_median": float(np.median([r["fd"][repr(s)]["scaled"]["cos"] for r in pool])),
                "ratio_median": float(
                    np.median([r["fd"][repr(s)]["scaled"]["ratio"] for r in pool])
                ),
            }
        return out

    crit_steps = [s for s in CRITERION_STEPS if s in steps]
    summ = summary(rows, crit_steps)
    met = bool(
        crit_steps and all(summ[repr(s)]["meet"] >= 5 for s in crit_steps) and len(designs) - 1 >= 5
    )
    summ_smooth = (
        summary(smoothed["rows"], [s for s in CRITERION_STEPS if s in smooth_steps])
        if smoothed
        else None
    )

    # --- the report
    print(
        f"jaxcable gradient usefulness: {platform.processor() or platform.machine()}, "
        f"{jax.devices()}, jax {jax.__version__}"
    )
    print(
        f"{spec.source}: {n_sim} training states, variables {names}, box widths {_fmt(sc)}; "
        f"{len(rand)} random admissible designs (seed {args.seed}, {refused} draws refused) "
        "and the initial one\n"
    )
    print(
        "Gradients in the optimiser's coordinates (g x box width). cos, ratio: AD against "
        "central FD of step s x box width.\n"
    )
    hdr = "| design | x | AD gradient | " + " | ".join(f"s={s:g}: cos / ratio / FD" for s in steps)
    print(hdr + " |")
    print("|" + "---|" * (3 + len(steps)))
    for r in rows:
        cells = []
        for s in steps:
            d = r["fd"][repr(s)]
            mark = " ✓" if d["scaled"]["ok"] else ""
            cells.append(
                f"{d['scaled']['cos']:.3f} / {d['scaled']['ratio']:.3f}{mark} / "
                f"{_fmt(d['grad_scaled'])}"
            )
        print(
            f"| {r['design']} | {_fmt(r['x'])} | {_fmt(r['ad_scaled'])} | "
            + " | ".join(cells)
            + " |"
        )
    print(
        "\nThe split J = SP penalty + rest (the rollouts' recovery cost): AD of each (x box "
        "width) and cos / ratio of each against its FD.\n"
    )
    print(
        "| design | J | SP margin N | SP penalty | AD penalty | AD rest | "
        + " | ".join(f"s={s:g}: penalty cos / ratio; rest cos / ratio" for s in steps)
        + " |"
    )
    print("|" + "---|" * (6 + len(steps)))
    for r in rows:
        cells = []
        for s in steps:
            d = r["fd"][repr(s)]
            pc, rc = d["penalty_scaled"], d["rest_scaled"]
            cells.append(
                f"{pc['cos']:.3f} / {pc['ratio']:.3f}; {rc['cos']:.3f} / {rc['ratio']:.3f}"
            )
        print(
            f"| {r['design']} | {r['value']:.4g} | {_fmt(r['sp_margin_N'])} | "
            f"{r['sp_penalty']:.4g} | {_fmt(r['ad_penalty_scaled'])} | "
            f"{_fmt(r['ad_rest_scaled'])} | " + " | ".join(cells) + " |"
        )
    print()
    for s in crit_steps:
        m = summ[repr(s)]
        print(
            f"s = {s:g}: {m['meet']} of {m['of']} random designs meet cos >= {COS_MIN} and "
            f"ratio in [{RATIO_LO}, {RATIO_HI}] (raw units: {m['meet_raw_units']}); cos min "
            f"{m['cos_min']:.3f}, median {m['cos_median']:.3f}; ratio median "
            f"{m['ratio_median']:.3f}"
        )
    print(f"criterion (>= 5 random designs at both 1e-3 and 1e-2): {'met' if met else 'missed'}\n")
    print("| what | compile s | steady s | x one objective |\n|---|---|---|---|")
    print(f"| objective (batch rollout, {n_sim} states) | {c_f:.1f} | {t_f:.2f} | 1.0 |")
    print(
        f"| gradient, forward mode (value included) | {c_grad:.1f} | {t_grad:.2f} | "
        f"{t_grad / t_f:.1f} |"
    )
    if smoothed:
        print(
            f"\nSmoothed objective: mean of J over K = {smoothed['K']} points x + "
            f"{smoothed['sigma']:g} x width x w_k (common random numbers); AD: the mean of "
            "the K gradients.\n"
        )
        print(
            "| design | AD gradient | "
            + " | ".join(f"s={s:g}: cos / ratio / FD" for s in smooth_steps)
            + " |"
        )
        print("|" + "---|" * (2 + len(smooth_steps)))
        for r in smoothed["rows"]:
            cells = []
            for s in smooth_steps:
                d = r["fd"][repr(s)]
                mark = " ✓" if d["scaled"]["ok"] else ""
                cells.append(
                    f"{d['scaled']['cos']:.3f} / {d['scaled']['ratio']:.3f}{mark} / "
                    f"{_fmt(d['grad_scaled'])}"
                )
            print(f"| {r['design']} | {_fmt(r['ad_scaled'])} | " + " | ".join(cells) + " |")
        print()
        for s, m in summ_smooth.items():
            print(
                f"smoothed, s = {float(s):g}: {m['meet']} of {m['of']} random designs meet the "
                f"criterion; cos min {m['cos_min']:.3f}, median {m['cos_median']:.3f}; ratio "
                f"median {m['ratio_median']:.3f}"
            )
    total = time.perf_counter() - t_start
    print(f"\nwall time {total:.0f} s")
    out = {
        "benchmark": "gradient_usefulness",
        "config": spec.source,
        "overrides": overrides,
        "training_states": n_sim,
        "variables": names,
        "lower": lo.tolist(),
        "width": sc.tolist(),
        "seed": args.seed,
        "refused_draws": refused,
        "steps": steps,
        "criterion": {
            "cos_min": COS_MIN,
            "ratio": [RATIO_LO, RATIO_HI],
            "steps": list(CRITERION_STEPS),
            "met": met,
        },
        "timings": {
            "objective_compile_s": c_f,
            "objective_steady_s": t_f,
            "gradient_compile_s": c_grad,
            "gradient_steady_s": t_grad,
            "gradient_in_objectives": t_grad / t_f,
            "wall_s": total,
        },
        "designs": rows,
        "summary": summ,
        "smoothed": smoothed,
        "smoothed_summary": summ_smooth,
        "profile": profile,
        "machine": f"{platform.processor() or platform.machine()}, {jax.devices()}",
        "jax": jax.__version__,
    }
    line = json.dumps(out)
    print(line)
    if args.json:
        Path(args.json).write_text(line + "\n")


if __name__ == "__main__":
    main()
