r"""The paper comparison of Figs. 5-7, computed from sweep datasets (never typed by hand).

:func:`map_summary`, :func:`margin_summary` and :func:`lines_summary` reduce the datasets of
``sweeps/fig5_fig6.toml``, ``sweeps/fig5_margin.toml`` and ``sweeps/fig7.toml``;
:func:`comparison_markdown` writes the README's comparison section from them
(``jaxcable figures`` regenerates it, and a test checks that the README matches).
"""

from __future__ import annotations

import numpy as np

from jaxcable.chunks import decode_attr

__all__ = ["map_summary", "margin_summary", "lines_summary", "comparison_markdown", "MARGINS"]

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


def lines_summary(ds) -> dict:
    r"""Per variant: the largest ``a_max`` on the lines, and the largest gaps between the
    on-line limits and the off-line envelope (upper: a line's maximum above the envelope's
    minimum of maxima; lower: the envelope's maximum of minima above a line's minimum), with
    the signed distance where each occurs."""
    from jaxcable.report.plots import line_envelope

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
#: The paper's connecting-path durations [s] (Fig. 15).
PAPER_CONNECT = {"cmin_1.1": 0.058, "cmin_1.4": 0.051}


def recovery_markdown(runs: dict, fig8: dict) -> str:
    r"""The README's recovery comparison (Markdown). ``runs``: case name (``"paper_case"``,
    ``"cmin_1.1"``, ``"cmin_1.4"``, ``"taumax_32"``, ``"taumax_37"``) -> ``(summary dict,
    rollout dataset)``; ``fig8``: start distance -> :class:`~jaxcable.simulate.LineTrace`."""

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
    fig8_rows = "\n".join(
        f"| {d:g} | {FIG8.get(d, '-')} | {int(tr.scenario)} | "
        + (f"{-float(np.min(np.asarray(tr.x))):.2f} m" if int(tr.scenario) == 3 else "-")
        + f" | {int(tr.replans)} |"
        for d, tr in fig8.items()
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
  line through the SP and the failure point):

| start distance [m] | paper's scenario | our scenario | first stop past the SP | new laws |
|---|---|---|---|---|
{fig8_rows}
"""


# --------------------------------------------------------------------------- failure studies

#: Speed bands [m/s] of the "where does the previous method fail" breakdown.
SPEED_BANDS = ((0.0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1.0 + 1e-9))


def study_summary(ds) -> dict:
    r"""The README's failure-study numbers from a study dataset (planning coordinate as names,
    :func:`jaxcable.io.store.open_study`): per variant the shares of clean recoveries, of states
    that reached the SP, with torque saturation, with a tension shortfall above 0.5 N, with no
    admissible acceleration on the line, with the replan budget exhausted, and the recovery time
    p50 / p95 (reached states); and where planning without actuator dynamics fails while
    planning with them is clean (by broken cable and by speed band, with the reasons)."""
    names = [str(p) for p in ds["planning"].values]
    sim = np.asarray(ds.simulated.isel(planning=0).values, bool)
    speed = np.linalg.norm(np.asarray(ds.v_fail.values), axis=1)[sim]
    broken = np.asarray(ds.broken.values)[sim]

    def get(name, var):
        return np.asarray(ds[var].sel(planning=name).values)[sim]

    out = {"states": int(sim.sum()), "variants": {}}
    for name in names:
        t = get(name, "recovery_time_s")
        t = t[np.isfinite(t)]
        out["variants"][name] = {
            "clean": float(get(name, "clean").mean()),
            "reached": float(get(name, "reached_sp").mean()),
            "torque_saturated": float((get(name, "torque_saturated_steps") > 0).mean()),
            "tension_shortfall": float((get(name, "tension_shortfall_N") > 0.5).mean()),
            "line_infeasible": float((get(name, "line_infeasible_steps") > 0).mean()),
            "replan_exhausted": float(get(name, "replan_exhausted").mean()),
            "p50": float(np.median(t)) if t.size else None,
            "p95": float(np.quantile(t, 0.95)) if t.size else None,
        }
    if "actuator" in names and "no_actuator" in names:
        lost = get("actuator", "clean") & ~get("no_actuator", "clean")
        gained = ~get("actuator", "clean") & get("no_actuator", "clean")
        reasons = {
            "torque saturated": get("no_actuator", "torque_saturated_steps") > 0,
            "tension shortfall": get("no_actuator", "tension_shortfall_N") > 0.5,
            "no admissible acceleration": get("no_actuator", "line_infeasible_steps") > 0,
            "SP not reached": ~get("no_actuator", "reached_sp"),
        }
        out["previous_fails"] = {
            "count": int(lost.sum()),
            "share": float(lost.mean()),
            "opposite": int(gained.sum()),
            "reasons": {
                k: float(v[lost].mean()) if lost.any() else 0.0 for k, v in reasons.items()
            },
            "by_cable": {int(c): float(lost[broken == c].mean()) for c in sorted(set(broken))},
            "by_speed": [
                (lo, hi, float(lost[(speed >= lo) & (speed < hi)].mean()))
                for lo, hi in SPEED_BANDS
                if ((speed >= lo) & (speed < hi)).any()
            ],
        }
    return out


def study_markdown(summary: dict, paper_check: dict | None = None) -> str:
    r"""The README's failure-study block (Markdown) from :func:`study_summary`;
    ``paper_check``: the paper case run as one state of a study against ``jaxcable simulate``
    (``{"max_rel_diff": ..., "fields": ...}``)."""

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f} %"

    def sec(x):
        return "n/a" if x is None else f"{x:.2f} s"

    rows = "\n".join(
        f"| `{name}` | {pct(v['clean'])} | {pct(v['reached'])} | {pct(v['torque_saturated'])} | "
        f"{pct(v['tension_shortfall'])} | {pct(v['line_infeasible'])} | "
        f"{pct(v['replan_exhausted'])} | {sec(v['p50'])} / {sec(v['p95'])} |"
        for name, v in summary["variants"].items()
    )
    text = (
        f"{summary['states']:,} failure states (`sweeps/failure_study.toml`), each recovered by "
        "every planning variant on the same plant with actuators; shares of the states:\n\n"
        "| planning | clean recovery | SP reached | torque saturated | tension shortfall "
        "> 0.5 N | no admissible acceleration | replans exhausted | recovery time p50 / p95 |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"{rows}\n"
    )
    prev = summary.get("previous_fails")
    if prev:
        reasons = ", ".join(f"{k} {pct(v)}" for k, v in prev["reasons"].items())
        cables = ", ".join(f"cable {c}: {pct(v)}" for c, v in prev["by_cable"].items())
        speeds = ", ".join(
            f"{lo:.2f}-{min(hi, 1.0):.2f} m/s: {pct(v)}" for lo, hi, v in prev["by_speed"]
        )
        text += (
            f"\nWhere the previous method fails: {prev['count']:,} states ({pct(prev['share'])}) "
            "recover cleanly when the line and the connecting path are planned with actuator "
            f"dynamics but not without them ({prev['opposite']:,} the other way round). Among "
            f"them, without actuator dynamics: {reasons}. By broken cable: {cables}. By speed "
            f"at the failure: {speeds}.\n"
        )
    if paper_check:
        text += (
            "\nThe paper case (`sweeps/paper_case.toml`) run as one state of a study gives the "
            f"summary of `jaxcable simulate` ({paper_check['fields']} metrics, largest relative "
            f"difference {paper_check['max_rel_diff']:.1e}).\n"
        )
    return text
