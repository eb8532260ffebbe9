r"""The paper comparison of Figs. 5-7, computed from sweep datasets (never typed by hand).

:func:`map_summary`, :func:`margin_summary` and :func:`lines_summary` reduce the datasets of
``sweeps/fig5_fig6.toml``, ``sweeps/fig5_margin.toml`` and ``sweeps/fig7.toml``;
:func:`comparison_markdown` writes the README's comparison section from them
(``jaxcable figures`` regenerates it, and a test checks that the README matches).
"""

from __future__ import annotations

import textwrap

import numpy as np

from jaxcable.chunks import decode_attr
from jaxcable.errors import PlotError

__all__ = [
    "map_summary",
    "margin_summary",
    "lines_summary",
    "comparison_markdown",
    "MARGINS",
    "survivability",
    "survivability_markdown",
]

#: Margins [m] by which the frame is grown when looking for the paper's 35 m/s^2.
MARGINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)
PAPER = {"max_without": 35.0, "max_with": 28.0, "envelope_gap": 8.0}


def _frame(ds):
    a = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    return a[:, 0].min(), a[:, 0].max(), a[:, 1].min(), a[:, 1].max()


def map_summary(ds) -> dict:
    r"""Per variant (key False / True): the maximum of ``a_max`` and where, the anchor of the
    broken cable's distance from it, the share and area of the feasible plane with
    ``a_min < 0`` (the static stability zone), and the infeasible share."""
    out = {}
    anchors = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    broken = int(ds.attrs.get("broken_cable", 0))
    dx = float(np.diff(ds["x"].values[:2])[0]) if ds.sizes["x"] > 1 else 0.0
    dy = float(np.diff(ds["y"].values[:2])[0]) if ds.sizes["y"] > 1 else 0.0
    for act in [bool(a) for a in ds["actuator"].values]:
        part = ds.sel(actuator=act).squeeze("z", drop=True).transpose("x", "y")
        hi = part["a_max"].values
        lo = part["a_min"].values
        feas = part["feasible"].values
        i, j = np.unravel_index(np.nanargmax(hi), hi.shape)
        where = np.array([float(part["x"][i]), float(part["y"][j])])
        near = float(np.linalg.norm(where - anchors[broken - 1, :2])) if broken else None
        stable = feas & (lo < 0)
        out[act] = {
            "max_a_max": float(hi[i, j]),
            "argmax_xy": where.tolist(),
            "argmax_to_broken_anchor_m": near,
            "min_a_max": float(np.nanmin(hi)),
            "stable_share": float(stable.sum() / max(feas.sum(), 1)),
            "stable_area_m2": float(stable.sum() * dx * dy),
            "infeasible_share": float(1.0 - feas.mean()),
            "points": int(feas.size),
        }
    return out


def margin_summary(ds, margins=MARGINS) -> dict:
    r"""The maximum of ``a_max`` inside the frame grown by each margin [m], per variant."""
    x0, x1, y0, y1 = _frame(ds)
    x, y = ds["x"], ds["y"]
    rows = {}
    for act in [bool(a) for a in ds["actuator"].values]:
        hi = ds["a_max"].sel(actuator=act).squeeze("z", drop=True)
        vals = []
        for m in margins:
            inside = (x >= x0 - m - 1e-9) & (x <= x1 + m + 1e-9)
            inside = inside & (y >= y0 - m - 1e-9) & (y <= y1 + m + 1e-9)
            vals.append(float(hi.where(inside).max(skipna=True)))
        rows[act] = vals
    return {"margins": list(margins), "max_a_max": rows}


def line_envelope(ds):
    r"""The off-line envelope of a lines sweep (paper Fig. 7): at every distance the minimum
    over the lines of the maxima and the maximum of the minima (lines infeasible there are
    skipped). Returns ``(env_max, env_min)`` DataArrays without the ``direction`` dimension."""
    if "direction" not in ds.dims or "distance" not in ds.dims:
        raise PlotError(f"an envelope needs direction and distance dimensions: {list(ds.dims)}")
    return ds["a_max"].min("direction", skipna=True), ds["a_min"].max("direction", skipna=True)


def lines_summary(ds) -> dict:
    r"""Per variant: the largest ``a_max`` on the lines, and the largest gaps between the
    on-line limits and the off-line envelope (upper: a line's maximum above the envelope's
    minimum of maxima; lower: the envelope's maximum of minima above a line's minimum), with
    the signed distance where each occurs."""
    env_max, env_min = line_envelope(ds)
    out = {}
    s = ds["distance"].values
    for act in [bool(a) for a in ds["actuator"].values]:
        hi = ds["a_max"].sel(actuator=act).transpose("direction", "distance").values
        lo = ds["a_min"].sel(actuator=act).transpose("direction", "distance").values
        up = hi - env_max.sel(actuator=act).values[None, :]
        down = env_min.sel(actuator=act).values[None, :] - lo
        iu = np.unravel_index(np.nanargmax(up), up.shape)
        idn = np.unravel_index(np.nanargmax(down), down.shape)
        out[act] = {
            "max_a_max": float(np.nanmax(hi)),
            "gap_upper": float(up[iu]),
            "gap_upper_at_m": float(s[iu[1]]),
            "gap_lower": float(down[idn]),
            "gap_lower_at_m": float(s[idn[1]]),
            # Distances where no acceleration is admissible on every line (envelope crossed).
            "envelope_empty_m": np.round(
                s[(env_min.sel(actuator=act) > env_max.sel(actuator=act)).values], 9
            ).tolist(),
            "lines": int(hi.shape[0]),
            "points_per_line": int(hi.shape[1]),
        }
    return out


def _where(distances) -> str:
    if not distances:
        return "none"
    return ", ".join(f"{d:.2f}" for d in distances) + " m"


def comparison_markdown(maps: dict, margin: dict, lines: dict) -> str:
    r"""The README's paper-comparison section (Markdown) from the three summaries."""

    def f(x, nd=1):
        return f"{x:.{nd}f}"

    wo, wi = maps[False], maps[True]
    lines_wo, lines_wi = lines[False], lines[True]
    ms = margin["margins"]
    mx = margin["max_a_max"]
    reach = [m for m, v in zip(ms, mx[False], strict=True) if v >= PAPER["max_without"]]
    reach_txt = (
        f"the maximum without actuator dynamics first reaches {PAPER['max_without']:g} m/s^2 "
        f"when the map extends {reach[0]:g} m beyond the frame"
        if reach
        else f"no margin up to {ms[-1]:g} m reaches {PAPER['max_without']:g} m/s^2"
    )
    if abs(wo["stable_share"] - wi["stable_share"]) < 1e-3:
        zone = (
            "The stability zone is the same with and without actuator dynamics: at rest the "
            "torque rows only bound the static tensions, and with this rho the motors can hold "
            "every tension up to tau_max."
        )
    else:
        zone = (
            "The torque rows shrink the stability zone from "
            f"{f(100 * wo['stable_share'])} % to {f(100 * wi['stable_share'])} % of the plane."
        )
    table = "\n".join(
        f"| {m:g} | {f(a)} | {f(b)} |" for m, a, b in zip(ms, mx[False], mx[True], strict=True)
    )

    def at(x, xy):
        return f"{f(x)} m/s^2 at ({f(xy[0], 2)}, {f(xy[1], 2)}) m"

    def zone_of(s):
        return f"{f(100 * s['stable_share'])} % ({f(s['stable_area_m2'], 2)} m^2)"

    def gap(s, key):
        return f"{f(s[key])} m/s^2 at s = {f(s[key + '_at_m'], 2)} m"

    rows = [
        (
            "max of a_max on z = 0.3 m inside the frame (Fig. 5)",
            "35 / 28 m/s^2",
            at(wo["max_a_max"], wo["argmax_xy"]),
            at(wi["max_a_max"], wi["argmax_xy"]),
        ),
        (
            "distance of that maximum from the broken cable's anchor (xy)",
            '"near the origin of cable 3"',
            f"{f(wo['argmax_to_broken_anchor_m'], 2)} m",
            f"{f(wi['argmax_to_broken_anchor_m'], 2)} m",
        ),
        (
            "static stability zone (a_min < 0), share of the feasible plane (Fig. 6)",
            "a zone around the SP",
            zone_of(wo),
            zone_of(wi),
        ),
        (
            "infeasible share of the plane",
            "-",
            f"{f(100 * wo['infeasible_share'], 3)} %",
            f"{f(100 * wi['infeasible_share'], 3)} %",
        ),
        (
            "max of a_max on the nine Fig. 7 lines",
            "-",
            f"{f(lines_wo['max_a_max'])} m/s^2",
            f"{f(lines_wi['max_a_max'])} m/s^2",
        ),
        (
            "largest gap, on-line maxima above the off-line envelope (Fig. 7)",
            "about 8 m/s^2 (with torques)",
            gap(lines_wo, "gap_upper"),
            gap(lines_wi, "gap_upper"),
        ),
        (
            "largest gap, off-line envelope above on-line minima (Fig. 7)",
            "-",
            gap(lines_wo, "gap_lower"),
            gap(lines_wi, "gap_lower"),
        ),
        (
            "distances where the off-line envelope is empty (max of minima > min of maxima)",
            "-",
            _where(lines_wo["envelope_empty_m"]),
            _where(lines_wi["envelope_empty_m"]),
        ),
    ]
    head = (
        "| quantity | paper | jaxcable, without actuator dynamics | "
        "jaxcable, with actuator dynamics |\n|---|---|---|---|\n"
    )
    main = head + "".join(f"| {a} | {b} | {c} | {d} |\n" for a, b, c, d in rows)
    return (
        main
        + f"""
Where could the paper's 35 m/s^2 come from? Inside the frame our map without actuator
dynamics peaks at {f(wo["max_a_max"])} m/s^2. Growing the map beyond the frame
(`sweeps/fig5_margin.toml`), {reach_txt}:

| margin beyond the frame [m] | max a_max without actuator [m/s^2] | with actuator [m/s^2] |
|---|---|---|
{table}

The Fig. 7 lines also leave the plane (up to 10 deg of elevation, z up to 0.73 m) and reach
{f(lines_wo["max_a_max"])} m/s^2 without actuator dynamics: points above z = 0.3 m give larger
limits too. With actuator dynamics our in-frame maximum, {f(wi["max_a_max"])} m/s^2, is the
paper's 28 to within {f(abs(wi["max_a_max"] - PAPER["max_with"]))} m/s^2. {zone}
"""
    )


# --------------------------------------------------------------------------- recovery (Figs. 8-15)

#: Fig. 8 of the paper: start distances [m] and the scenario it shows at each.
FIG8 = {1.3: 1, 1.7: 2, 2.2: 3}
#: The paper's first stop past the SP from the 2.2 m start of Fig. 8 [m].
PAPER_FIG8_STOP = 0.7
#: The two limit sets of the Fig. 8 comparison: name -> ``Settings.actuator`` (with the torque
#: rows of eq. 17, or the tension-only limits of the paper's previous method).
FIG8_LIMITS = {"actuator": True, "tension_only": False}


def fig8_line(tr) -> dict:
    r"""What the Fig. 8 table shows of one :class:`~jaxcable.recovery.rollout.LineTrace`:
    ``scenario``, ``stop`` (first stop past the SP [m], scenario 3 only, else None),
    ``replans`` (new laws), and the steps of the line with no admissible acceleration
    (``infeasible_steps``, with the distances to the SP where they start and end,
    ``infeasible_from``, ``infeasible_to`` [m]). The trace's limits are NaN both where the
    limits LP is infeasible and after the line; steps up to the last finite limit are on the
    line."""
    x, lo = np.asarray(tr.x), np.asarray(tr.lo)
    scenario = int(tr.scenario)
    finite = np.flatnonzero(np.isfinite(lo))
    on_line = np.arange(finite[-1] + 1) if finite.size else np.arange(0)
    bad = on_line[~np.isfinite(lo[on_line])]
    return {
        "scenario": scenario,
        "stop": -float(np.min(x)) if scenario == 3 else None,
        "replans": int(tr.replans),
        "infeasible_steps": int(bad.size),
        "infeasible_from": float(x[bad[0]]) if bad.size else None,
        "infeasible_to": float(x[bad[-1]]) if bad.size else None,
    }


#: The paper's connecting-path durations [s] (Fig. 15).
PAPER_CONNECT = {"cmin_1.1": 0.058, "cmin_1.4": 0.051}


def recovery_markdown(runs: dict, fig8: dict) -> str:
    r"""The README's recovery comparison (Markdown). ``runs``: case name (``"paper_case"``,
    ``"cmin_1.1"``, ``"cmin_1.4"``, ``"taumax_32"``, ``"taumax_37"``) -> ``(summary dict,
    rollout dataset)``; ``fig8``: limit set of :data:`FIG8_LIMITS` -> start distance ->
    :class:`~jaxcable.recovery.rollout.LineTrace`
    (:func:`~jaxcable.report.figures.recovery_results`)."""

    def f(x, nd=3):
        return "n/a" if x is None else f"{x:.{nd}f}"

    def motor2(ds):
        after = ds["time"].values > float(ds.attrs.get("case_t_fail", 0.5))
        return float(ds["torque"].values[after, 1].max())

    rows = []
    for name, (s, ds) in runs.items():
        reached = "yes" if s["reached_sp"] else "no"
        rows.append(
            f"| `{name}` | {reached} ({f(1e3 * s['final_position_error_m'], 2)} mm, "
            f"{f(1e3 * s['final_speed_m_s'], 2)} mm/s) | {f(s['connecting_path_s'])} | "
            f"{f(s['recovery_time_s'], 2)} | {f(s['min_live_tension_N'], 2)} / "
            f"{f(s['max_live_tension_N'], 1)} | {f(motor2(ds), 3)} | {s['scenario']} | "
            f"{s['torque_saturated_steps']} / {s['line_infeasible_steps']} / "
            f"{s['plant_tension_violations']} |"
        )
    table = "\n".join(rows)
    c11 = runs["cmin_1.1"][0]["connecting_path_s"]
    c14 = runs["cmin_1.4"][0]["connecting_path_s"]
    ratio = 100 * (c11 / c14 - 1) if c11 and c14 else float("nan")
    lines = {k: {d: fig8_line(tr) for d, tr in fig8[k].items()} for k in FIG8_LIMITS}

    def cells(li):
        stop = "-" if li["stop"] is None else f"{li['stop']:.2f} m"
        none = (
            "-"
            if not li["infeasible_steps"]
            else f"from {li['infeasible_from']:.2f} to {li['infeasible_to']:.2f} m before the SP "
            f"({li['infeasible_steps']} steps)"
        )
        return f"{li['scenario']} | {stop} | {li['replans']} | {none}"

    fig8_rows = "\n".join(
        f"| {d:g} | {FIG8.get(d, '-')} | {cells(lines['actuator'][d])} | "
        f"{cells(lines['tension_only'][d])} |"
        for d in fig8["actuator"]
    )
    act, ten = lines["actuator"], lines["tension_only"]
    far, mid = max(FIG8), sorted(FIG8)[1]
    act_bad = [d for d, li in act.items() if li["infeasible_steps"]]
    if act_bad and not any(li["infeasible_steps"] for li in ten.values()) and ten[far]["stop"]:
        li = act[act_bad[-1]]
        then = "" if li["stop"] is None else f" and then stops {li['stop']:.2f} m past the SP"
        fig8_verdict = (
            f"The paper's Fig. 8 was most likely drawn with the tension-only limits (its previous "
            f"method): with them every start has an admissible acceleration all along the line "
            f"and the {far:g} m start stops {ten[far]['stop']:.2f} m past the SP (paper "
            f"{PAPER_FIG8_STOP:g} m), while with the actuator rows the {act_bad[-1]:g} m start "
            f"has no admissible acceleration on its first "
            f"{li['infeasible_from'] - li['infeasible_to']:.2f} m (a coast the paper's figure "
            f"does not show){then}."
        )
        if act[mid]["scenario"] == ten[mid]["scenario"] == 3:
            fig8_verdict += (
                f" Neither limit set gives the paper's scenario 2 at {mid:g} m on our line: both "
                f"pass the SP, by {act[mid]['stop']:.2f} and {ten[mid]['stop']:.2f} m."
            )
    else:
        fig8_verdict = (
            "Which limit set the paper's Fig. 8 used does not follow from these rows alone: "
            "compare their scenarios and stops with the paper's."
        )
    fig8_cols = "our scenario | first stop past the SP | new laws | no admissible acceleration"
    fig8_head = (
        f"| start distance [m] | paper's scenario | with actuator: {fig8_cols} | "
        f"tension only: {fig8_cols} |\n" + "|---" * 10 + "|"
    )
    head = (
        "| case | SP reached (error, speed at the end) | connecting path [s] | recovery [s] | "
        "live tension min / max [N] | motor 2 max torque after failure [N m] | line scenario | "
        "steps: torque saturated / no admissible acceleration / plant tension outside bounds |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    return f"""\
{head}
{table}

* Connecting path: c_min = -1.1 N m takes {f(c11)} s (paper 0.058 s), c_min = -1.4 N m
  {f(c14)} s (paper 0.051 s): the stricter limit is {ratio:.0f} % longer (paper 13 %).
* Fig. 8 (planner alone, ideal tracking, exact limits, from 0.64 m/s towards the SP along the
  line through the SP and the failure point), with the actuator rows (`Settings(actuator=True)`)
  and with the tension-only limits (`actuator=False`):

{fig8_head}
{fig8_rows}

{textwrap.fill(fig8_verdict, 96)}
"""


# --------------------------------------------------------------------------- failure studies

#: Speed bands [m/s] of the "where does the previous method fail" breakdown.
SPEED_BANDS = ((0.0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1.0 + 1e-9))


def _robot_torque_range(ds) -> float:
    """``c_max - c_min`` of the study's robot [N m] (its attributes), the tolerance's scale."""
    robot = decode_attr(ds.attrs, "robot") if "robot" in ds.attrs else {}
    try:
        return float(np.max(robot["c_max"]) - np.min(robot["c_min"]))
    except (KeyError, TypeError, ValueError):
        return float("nan")


def _q(x, q):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else None


def study_summary(ds) -> dict:
    r"""The README's failure-study numbers from a study dataset (planning coordinate as names).

    Per variant: the counts (and so shares with Wilson intervals, :mod:`jaxcable.report.stats`)
    of clean recoveries, SP reached, unfinished strategies and of each violation **in the
    strategy** (connecting path and line; the hold is never judged), the recovery time p50 /
    p95 (reached states). Paired: the difference in clean share of ``actuator`` against each
    other variant on the same states (Newcombe's interval). Where the previous method fails
    (clean with actuator dynamics, not without): the phase that first violated, the torque
    excess (median, p95; N m and % of the torque range) and the saturated time per phase."""
    from jaxcable.report.stats import paired_difference

    names = [str(p) for p in ds["planning"].values]
    sim = np.asarray(ds.simulated.isel(planning=0).values, bool)
    speed = np.linalg.norm(np.asarray(ds.v_fail.values), axis=1)[sim]
    broken = failure_keys(ds)[sim]
    dt = 1.0 / float(decode_attr(ds.attrs, "settings").get("rate", 1000.0))
    c_range = _robot_torque_range(ds)

    def get(name, var):
        return np.asarray(ds[var].sel(planning=name).values)[sim]

    n = int(sim.sum())
    out = {"states": n, "dt": dt, "torque_range": c_range, "variants": {}, "paired": {}}
    for name in names:
        t = get(name, "recovery_time_s")
        out["variants"][name] = {
            "clean": int(get(name, "clean").sum()),
            "reached": int(get(name, "reached_sp").sum()),
            "unfinished": int(get(name, "strategy_unfinished").sum()),
            "torque_saturated": int((get(name, "torque_saturated_steps") > 0).sum()),
            "tension_shortfall": int((get(name, "tension_shortfall_steps") > 0).sum()),
            "plant_violation": int((get(name, "plant_tension_violations") > 0).sum()),
            "line_infeasible": int((get(name, "line_infeasible_steps") > 0).sum()),
            "replan_exhausted": int(get(name, "replan_exhausted").sum()),
            "connect_fallback": int((get(name, "connect_fallback_steps") > 0).sum()),
            "first_connect": int((get(name, "first_violation_phase") == 1).sum()),
            "first_line": int((get(name, "first_violation_phase") == 2).sum()),
            "p50": _q(t, 0.5),
            "p95": _q(t, 0.95),
        }
    if "actuator" in names:
        for other in names:
            if other == "actuator":
                continue
            pd = paired_difference(get("actuator", "clean"), get(other, "clean"))
            out["paired"][other] = {
                "diff": float(pd.diff),
                "lo": float(pd.lo),
                "hi": float(pd.hi),
                "only_actuator": int(pd.only_x),
                "only_other": int(pd.only_y),
            }
    if "actuator" in names and "no_actuator" in names:
        lost = get("actuator", "clean") & ~get("no_actuator", "clean")
        first = get("no_actuator", "first_violation_phase")[lost]
        excess = get("no_actuator", "torque_excess_Nm")[lost]
        phases = {}
        for ph, label in (("connect", "connecting path"), ("line", "line")):
            steps = get("no_actuator", f"torque_saturated_steps_{ph}")[lost]
            ex = get("no_actuator", f"torque_excess_Nm_{ph}")[lost]
            hit = steps > 0
            phases[label] = {
                "saturated": int(hit.sum()),
                "excess_p50": _q(ex[hit], 0.5),
                "excess_p95": _q(ex[hit], 0.95),
                "ms_p50": _q(steps[hit] * dt * 1e3, 0.5),
                "ms_p95": _q(steps[hit] * dt * 1e3, 0.95),
            }
        out["previous_fails"] = {
            "count": int(lost.sum()),
            "opposite": int((~get("actuator", "clean") & get("no_actuator", "clean")).sum()),
            "first_connect": int((first == 1).sum()),
            "first_line": int((first == 2).sum()),
            "not_reached": int((~get("no_actuator", "reached_sp")[lost]).sum()),
            "excess_p50": _q(excess, 0.5),
            "excess_p95": _q(excess, 0.95),
            "phases": phases,
            "by_cable": {
                c: (int(lost[broken == c].sum()), int((broken == c).sum()))
                for c in sorted(set(broken), key=lambda k: (isinstance(k, str), str(k)))
            },
            "by_speed": [
                (lo, hi, int(lost[band].sum()), int(band.sum()))
                for lo, hi in SPEED_BANDS
                for band in [(speed >= lo) & (speed < hi)]
                if band.any()
            ],
        }
    return out


def study_markdown(
    summary: dict,
    paper_check: dict | None = None,
    file: str = "sweeps/failure_study.toml",
    line_alone: dict | None = None,
) -> str:
    r"""The README's failure-study block (Markdown) from :func:`study_summary`;
    ``paper_check``: the paper case inside a batch against ``jaxcable simulate``
    (:func:`jaxcable.report.figures.paper_case_as_study`); ``line_alone``: the summary of
    ``sweeps/failure_study_towards_sp.toml`` (velocities towards the SP: the line's own share
    of the claim)."""
    from jaxcable.report.stats import format_share

    n = summary["states"]

    def share(k):
        return format_share(k, n)

    def pct_of(k, m):
        return "n/a" if m == 0 else f"{100 * k / m:.1f} %"

    def sec(x):
        return "n/a" if x is None else f"{x:.2f} s"

    def num(x, nd=3):
        return "n/a" if x is None else f"{x:.{nd}f}"

    rows = "\n".join(
        f"| `{name}` | {share(v['clean'])} | {share(v['reached'])} | {share(v['unfinished'])} | "
        f"{share(v['torque_saturated'])} | {share(v['tension_shortfall'])} | "
        f"{share(v['plant_violation'])} | {share(v['line_infeasible'])} | "
        f"{share(v['replan_exhausted'])} | {sec(v['p50'])} / {sec(v['p95'])} |"
        for name, v in summary["variants"].items()
    )
    text = (
        f"{n:,} failure states (`{file}`), each recovered by every planning variant on the "
        "same plant with actuators. Shares of the states with 95 % Wilson intervals; every "
        "violation is counted in the strategy (connecting path and line) only, beyond the one "
        "tolerance (1 % of the limit's range; docs/recovery.md):\n\n"
        "| planning | clean recovery | SP reached | strategy unfinished | torque saturated | "
        "tension shortfall | plant tension out of bounds | no admissible acceleration | "
        "replans exhausted | recovery time p50 / p95 |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
        f"{rows}\n"
    )
    if summary["paired"]:
        text += "\nPaired on the same states, clean share of `actuator` minus:\n\n"
        text += (
            "| against | difference [95 % interval] | clean only with `actuator` | "
            "clean only with the other |\n|---|---|---|---|\n"
        )
        for other, p in summary["paired"].items():
            text += (
                f"| `{other}` | {100 * p['diff']:+.1f} points [{100 * p['lo']:+.1f}, "
                f"{100 * p['hi']:+.1f}] (Newcombe) | {p['only_actuator']:,} | "
                f"{p['only_other']:,} |\n"
            )
    prev = summary.get("previous_fails")
    if prev:
        k = prev["count"]
        rng = summary["torque_range"]

        def nm(x):
            if x is None:
                return "n/a"
            return f"{x:.3f} N m ({100 * x / rng:.1f} % of the torque range)"

        text += (
            f"\nWhere the previous method fails: {k:,} states recover cleanly when the line and "
            "the connecting path are planned with actuator dynamics but not without them "
            f"({prev['opposite']:,} the other way round). Without actuator dynamics, the first "
            f"violation is in the connecting path in {pct_of(prev['first_connect'], k)} of them "
            f"and on the line in {pct_of(prev['first_line'], k)}; the SP is not reached in "
            f"{pct_of(prev['not_reached'], k)}. The largest torque excess: median "
            f"{nm(prev['excess_p50'])}, p95 {nm(prev['excess_p95'])}.\n\n"
            "| phase (no actuator dynamics) | states with a torque saturated | excess p50 / p95 "
            "[N m] | saturated time p50 / p95 [ms] |\n|---|---|---|---|\n"
        )
        for label, ph in prev["phases"].items():
            text += (
                f"| {label} | {pct_of(ph['saturated'], k)} | {num(ph['excess_p50'])} / "
                f"{num(ph['excess_p95'])} | {num(ph['ms_p50'], 0)} / {num(ph['ms_p95'], 0)} |\n"
            )
        cables = ", ".join(
            f"cable{'s' if isinstance(c, str) else ''} {c}: {pct_of(a, b)}"
            for c, (a, b) in prev["by_cable"].items()
        )
        speeds = ", ".join(
            f"{lo:.2f}-{min(hi, 1.0):.2f} m/s: {pct_of(a, b)}" for lo, hi, a, b in prev["by_speed"]
        )
        text += (
            f"\nShare of such states by broken cable: {cables}; by speed at the failure: "
            f"{speeds}.\n"
        )
    if line_alone:
        m = line_alone["states"]
        text += (
            f"\nThe straight line alone (`sweeps/failure_study_towards_sp.toml`: {m:,} failure "
            "states of the same kind whose velocity points at the SP, so that the connecting "
            "path ends at once):\n\n| planning | clean recovery | torque saturated (strategy) "
            "| SP reached |\n|---|---|---|---|\n"
        )
        for name, v in line_alone["variants"].items():
            text += (
                f"| `{name}` | {format_share(v['clean'], m)} | "
                f"{format_share(v['torque_saturated'], m)} | {format_share(v['reached'], m)} |\n"
            )
        for other, p in line_alone["paired"].items():
            text += (
                f"\nPaired, `actuator` minus `{other}` on the line alone: "
                f"{100 * p['diff']:+.1f} points [{100 * p['lo']:+.1f}, {100 * p['hi']:+.1f}].\n"
            )
    if paper_check:
        agree = paper_check["max_rel_diff"] <= 1e-9 and paper_check["max_abs_diff_small"] <= 1e-12
        verdict = (
            "agree: flags and counts exactly, values to 1e-9 relative (the "
            f"{paper_check['small']} rounding-level values below 1e-6 to 1e-12 absolute)"
            if agree
            else f"DIFFER: largest relative difference {paper_check['max_rel_diff']:.1e}, "
            f"absolute {paper_check['max_abs_diff_small']:.1e} on rounding-level values"
        )
        text += (
            "\nThe paper case (`sweeps/paper_case.toml`) rolled out inside a batch of "
            f"{paper_check['batch']} failure states and alone (`jaxcable simulate`): its "
            f"{paper_check['fields']} metrics {verdict}.\n"
        )
    return text


def headline_markdown(summary: dict) -> str:
    """The README intro's one sentence on the claim, from the same :func:`study_summary`."""
    from jaxcable.report.stats import format_share

    n, v = summary["states"], summary["variants"]
    if "actuator" not in v or "no_actuator" not in v:
        return ""
    p = summary["paired"]["no_actuator"]
    return (
        f"at scale, {format_share(v['actuator']['clean'], n)} clean recoveries with actuator "
        f"dynamics against {format_share(v['no_actuator']['clean'], n)} without, a paired "
        f"difference of {100 * p['diff']:+.1f} points [{100 * p['lo']:+.1f}, "
        f"{100 * p['hi']:+.1f}] on {n:,} failure states\n"
    )


def failure_keys(ds) -> np.ndarray:
    r"""Each state's broken set (object array): its cable (1-based ``int``) or, in a study of
    two failures, ``"a-b"`` for a pair (``a`` fails first)."""
    second = np.asarray(ds.broken2.values) if "broken2" in ds.coords else None
    return _failure_keys(np.asarray(ds.broken.values), second)


def _failure_keys(broken: np.ndarray, broken2: np.ndarray | None) -> np.ndarray:
    keys = np.empty(broken.shape, dtype=object)
    keys[:] = [int(a) for a in broken]
    if broken2 is not None:
        pair = broken2 > 0
        keys[pair] = [f"{a}-{b}" for a, b in zip(broken[pair], broken2[pair], strict=True)]
    return keys


#: The study variables the survivability table reads (each ``(planning, state)``).
_SURVIVABILITY_VARS = ("simulated", "clean", "reached_sp", "recovery_time_s")


def survivability(ds) -> dict:
    r"""A robot's survivability from a failure study: per planning variant and per broken
    cable (1-based, as in the study's ``broken`` coordinate; with two failures, per pair
    ``"a-b"`` of ``broken`` and ``broken2``, a row of one failure keeping its cable number),
    the simulated states, the clean
    recoveries and the states that reached the SP, and the recovery time p50 / p95 of the
    states that reached it (issue 17's table; shares with Wilson intervals in
    :func:`survivability_markdown`). States outside the nominal workspace (not simulated) are
    left out. :func:`survivability_of_store` is the same table read from a store with Zarr
    alone."""

    def by_variant(name):  # (planning, state) as NumPy, each variable read once
        da = ds[name]
        return np.moveaxis(np.asarray(da.values), da.get_axis_num("planning"), 0)

    # (NumPy indexing, not xarray's: its first indexing imports dask where it is installed.)
    return _survivability(
        str(ds.attrs.get("study_name", "study")),
        [str(p) for p in ds["planning"].values],
        failure_keys(ds),
        {name: by_variant(name) for name in _SURVIVABILITY_VARS},
    )


def survivability_of_store(path) -> dict:
    r""":func:`survivability` of the finished study store at ``path``, its few variables read
    with Zarr alone (:func:`~jaxcable.io.store.read_variables`): the command line prints the
    table after a study without importing xarray and pandas (~0.3-0.4 s of a small study's
    ~4 s on this project's 2-core machine, where the imports shared the cores with the
    chunks). Raises :class:`~jaxcable.errors.StoreError` as
    :func:`~jaxcable.io.store.open_study`."""
    from jaxcable.io.store import read_variables
    from jaxcable.studies.engine import FORMAT

    names = ["planning", "broken", *_SURVIVABILITY_VARS]
    values, attrs = read_variables(path, FORMAT, "study", names, optional=("broken2",))

    def by_variant(name):
        dims, x = values[name]
        return np.moveaxis(x, dims.index("planning"), 0)

    second = values["broken2"][1] if "broken2" in values else None
    return _survivability(
        str(attrs.get("study_name", "study")),
        [str(p) for p in values["planning"][1]],
        _failure_keys(values["broken"][1], second),
        {name: by_variant(name) for name in _SURVIVABILITY_VARS},
    )


def _survivability(study: str, names: list, keys: np.ndarray, arrays: dict) -> dict:
    """The table of :func:`survivability` from NumPy: ``arrays[name]`` ``(planning, state)``."""
    sim = arrays["simulated"][0].astype(bool)
    cleans = arrays["clean"].astype(bool)
    reacheds = arrays["reached_sp"].astype(bool)
    times = arrays["recovery_time_s"].astype(float)
    order = list(dict.fromkeys(k for k, ok in zip(keys, sim, strict=True) if ok))
    order.sort(key=lambda k: (isinstance(k, str), tuple(map(int, str(k).split("-")))))
    out = {"study": study, "variants": {}}
    for i, name in enumerate(names):
        clean, reached, t = cleans[i], reacheds[i], times[i]
        rows = {}
        for c in order:
            m = sim & (keys == c)
            rows[c] = {
                "states": int(m.sum()),
                "clean": int(clean[m].sum()),
                "reached": int(reached[m].sum()),
                "p50": _q(t[m & reached], 0.5),
                "p95": _q(t[m & reached], 0.95),
            }
        out["variants"][name] = rows
    return out


def survivability_markdown(summary: dict) -> str:
    r"""The survivability table of :func:`survivability` (Markdown): one row per broken
    cable, per planning variant the clean share and the share that reached the SP with 95 %
    Wilson intervals, and the recovery time p95."""
    from jaxcable.report.stats import format_share

    names = list(summary["variants"])
    pairs = any(isinstance(c, str) for c in summary["variants"][names[0]])
    head = f"| broken {'cables' if pairs else 'cable'} | states |" + "".join(
        f" clean (`{n}`) | SP reached (`{n}`) | p95 [s] (`{n}`) |" for n in names
    )
    sep = "|---|---|" + "---|---|---|" * len(names)
    first = summary["variants"][names[0]]
    lines = [head, sep]
    for c in first:
        row = f"| {c} | {first[c]['states']:,} |"
        for n in names:
            v = summary["variants"][n][c]
            p95 = "n/a" if v["p95"] is None else f"{v['p95']:.2f}"
            row += (
                f" {format_share(v['clean'], v['states'])} |"
                f" {format_share(v['reached'], v['states'])} | {p95} |"
            )
        lines.append(row)
    return "\n".join(lines) + "\n"
