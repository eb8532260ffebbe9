r"""Figures of sweeps in the style of the paper: heat maps (Figs. 5-6) and lines (Fig. 7).

The functions take an :class:`xarray.Dataset` (:func:`jaxcable.io.store.open_sweep` or
:func:`jaxcable.maps.engine.compute`) and return a :class:`matplotlib.figure.Figure` built without
pyplot (no global state; works headless). In a notebook, display the returned figure or pass
your own ``fig``.
"""

from __future__ import annotations

import numpy as np

from jaxcable.chunks import decode_attr
from jaxcable.errors import PlotError
from jaxcable.report.comparison import line_envelope, survivability

__all__ = [
    "select",
    "plot_maps",
    "plot_lines",
    "line_envelope",
    "plot_dataset",
    "dataset_kind",
    "plot_rollout",
    "plot_study_summary",
    "plot_survivability",
    "plot_study_maps",
    "plot_tornado",
    "PLOT_VARS",
    "PlotError",
]

_TITLES = {False: "without actuator dynamics", True: "with actuator dynamics"}
_VAR_LABEL = {"a_max": "maximum acceleration", "a_min": "minimum acceleration"}


def select(ds, sel: dict | None = None, keep: tuple[str, ...] = ()):
    r"""Select ``sel`` (name -> value, nearest coordinate) and squeeze length-1 dimensions
    that are not in ``keep``; raise :class:`PlotError` naming any dimension left over."""
    sel = dict(sel or {})
    for name, value in list(sel.items()):
        if name not in ds.dims:
            raise PlotError(
                f"sel: {name!r} is no dimension of the dataset; dimensions are {list(ds.dims)}",
                field="sel",
            )
        coord = ds[name]
        if coord.dtype == bool:
            sel[name] = bool(value) if not isinstance(value, str) else value.lower() == "true"
    exact = {k: v for k, v in sel.items() if ds[k].dtype == bool}
    near = {k: v for k, v in sel.items() if k not in exact}
    if exact:
        ds = ds.sel(exact)
    if near:
        ds = ds.sel(near, method="nearest")
    extra = [d for d in ds.dims if d not in keep and ds.sizes[d] > 1]
    if extra:
        choices = "; ".join(
            f"{d}: {np.asarray(ds[d].values)[:6].round(6).tolist()}"
            + (" ..." if ds.sizes[d] > 6 else "")
            for d in extra
        )
        first = np.asarray(ds[extra[0]].values).ravel()[0]
        raise PlotError(
            f"sel: the plot needs one value of {extra} ({choices})",
            fix=f"pass sel={{{extra[0]!r}: {first:g}}} (nearest value)",
            cli_fix=f"pass --sel NAME=VALUE (nearest), e.g. --sel {extra[0]}={first:g}",
            field="sel",
        )
    return ds.squeeze([d for d in ds.dims if d not in keep and ds.sizes[d] == 1], drop=False)


def _new_figure(fig, ncols, nrows=1):
    from matplotlib.figure import Figure

    if fig is None:
        fig = Figure(figsize=(5.6 * ncols, 3.9 * nrows), layout="constrained")
    axes = np.asarray(fig.subplots(nrows, ncols, squeeze=False))
    return fig, axes


def plot_maps(ds, var: str = "a_max", *, sel: dict | None = None, fig=None):
    r"""Heat maps of ``var`` (``"a_max"``, ``"a_min"`` or ``"both"``) over ``(x, y)``, one
    panel per ``actuator`` variant with one shared colour scale per variable, the safe pose
    marked, the anchors drawn (the broken one crossed) and the static stability boundary
    (``a_min = 0``, dashed) drawn. Infeasible points are grey."""
    import matplotlib as mpl

    derivs = [str(v) for v in ds.data_vars if str(v).startswith("d_a_")]
    if var not in ("a_max", "a_min", "both", *derivs):
        more = f" (or a derivative: {', '.join(derivs)})" if derivs else ""
        raise PlotError(f"var: expected a_max, a_min or both{more}, got {var!r}", field="var")
    ds = select(ds, sel, keep=("actuator", "x", "y"))
    if "x" not in ds.dims or "y" not in ds.dims:
        raise PlotError(f"a map needs x and y dimensions; this sweep has {list(ds.dims)}")
    variables = ["a_max", "a_min"] if var == "both" else [var]
    acts = [bool(a) for a in np.atleast_1d(ds["actuator"].values)]
    fig, axes = _new_figure(fig, len(acts), len(variables))
    base = mpl.colormaps["viridis"].with_extremes(bad="0.85")
    x, y = ds["x"].values, ds["y"].values
    anchors = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    broken = int(ds.attrs.get("broken_cable", 0))
    target = decode_attr(ds.attrs, "target") if ds.attrs.get("target") else None
    for row, name in enumerate(variables):
        data = ds[name].transpose(..., "x", "y")
        lo, hi = float(np.nanmin(data.values)), float(np.nanmax(data.values))
        cmap = base
        norm = mpl.colors.Normalize(vmin=lo, vmax=hi)
        if name != "a_max" and lo < 0 < hi:
            # Diverging about 0: blue is the static stability zone (a_min < 0, Fig. 6).
            cmap = mpl.colormaps["RdBu_r"].with_extremes(bad="0.85")
            norm = mpl.colors.TwoSlopeNorm(vcenter=0.0, vmin=lo, vmax=hi)
        for col, act in enumerate(acts):
            ax = axes[row, col]
            part = data.sel(actuator=act) if "actuator" in data.dims else data
            vals = np.asarray(part.values).T  # (y, x) for pcolormesh
            mesh = ax.pcolormesh(x, y, vals, cmap=cmap, norm=norm, shading="nearest")
            a_min = ds["a_min"].sel(actuator=act) if "actuator" in ds["a_min"].dims else ds.a_min
            zmin = np.asarray(a_min.transpose("x", "y").values).T
            if np.nanmin(zmin) < 0 < np.nanmax(zmin):
                ax.contour(
                    x,
                    y,
                    np.nan_to_num(zmin, nan=np.nanmax(zmin)),
                    levels=[0.0],
                    colors="k",
                    linestyles="--",
                    linewidths=1.2,
                )
            for i, a in enumerate(anchors):
                style = (
                    dict(marker="x", color="red", s=70)
                    if i + 1 == broken
                    else dict(marker="s", color="k", s=25)
                )
                ax.scatter([a[0]], [a[1]], zorder=3, clip_on=False, **style)
            if target is not None and ds.attrs.get("direction_rule") == "towards":
                ax.scatter(
                    [target[0]],
                    [target[1]],
                    marker="*",
                    s=160,
                    color="white",
                    edgecolors="k",
                    zorder=4,
                    label="SP",
                )
            ax.set_aspect("equal")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            letter = "abcdefgh"[row * len(acts) + col]
            label = _VAR_LABEL.get(name, name.replace("d_a_", "d a_").replace("_d_", " / d "))
            ax.set_title(f"({letter}) {label}, {_TITLES[act]}", fontsize=10)
        units = ds[name].attrs.get("units", "m/s^2").replace("m/s^2", "m/s$^2$")
        fig.colorbar(mesh, ax=list(axes[row]), label=f"{name} [{units}]", shrink=0.9)
    z = ds["z"].values if "z" in ds.coords else None
    where = f" at z = {float(np.ravel(z)[0]):g} m" if z is not None and np.size(z) == 1 else ""
    label = f"cable {broken} broken" if broken else "intact robot"
    fig.suptitle(
        f"{ds.attrs.get('sweep_name', '')}: limits towards the SP{where}, {label}; "
        "dashed: a_min = 0 (static stability boundary); grey: infeasible",
        fontsize=10,
    )
    return fig


def plot_lines(ds, *, sel: dict | None = None, fig=None):
    r"""Fig. 7 style: limits against the signed distance along each line, maxima red, minima
    blue, the off-line envelope black; one panel per ``actuator`` variant, shared y scale."""
    ds = select(ds, sel, keep=("actuator", "direction", "distance"))
    acts = [bool(a) for a in np.atleast_1d(ds["actuator"].values)]
    fig, axes = _new_figure(fig, len(acts))
    env_max, env_min = line_envelope(ds)
    s = ds["distance"].values
    for col, act in enumerate(acts):
        ax = axes[0, col]

        def part(da, act=act):
            return da.sel(actuator=act) if "actuator" in da.dims else da

        hi = part(ds["a_max"]).transpose("direction", "distance").values
        lo = part(ds["a_min"]).transpose("direction", "distance").values
        for i in range(hi.shape[0]):
            ax.plot(s, hi[i], color="tab:red", lw=0.9, alpha=0.7, label="max" if i == 0 else None)
            ax.plot(s, lo[i], color="tab:blue", lw=0.9, alpha=0.7, label="min" if i == 0 else None)
        ax.plot(s, part(env_max).values, color="k", lw=2.2, label="off-line envelope")
        ax.plot(s, part(env_min).values, color="k", lw=2.2)
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.axvline(0.0, color="0.5", lw=0.6, ls=":")
        ax.set_xlabel("signed distance from the SP along the line [m]")
        ax.set_ylabel("acceleration along d [m/s$^2$]")
        ax.set_title(f"({'ab'[col]}) {_TITLES[act]}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    y = [ax.get_ylim() for ax in axes[0]]
    for ax in axes[0]:
        ax.set_ylim(min(a for a, _ in y), max(b for _, b in y))
    n = ds.sizes["direction"]
    fig.suptitle(
        f"{ds.attrs.get('sweep_name', '')}: limits along {n} lines through the SP "
        f"(d = -e; distance > 0 on the sector side)",
        fontsize=10,
    )
    return fig


#: What ``var`` may be for each kind of dataset (:func:`plot_dataset`).
PLOT_VARS = {
    "sweep": ("a_max", "a_min", "both"),
    "study": ("summary", "clean", "recovery_time", "survivability"),
    "rollout": ("panels",),
}


def dataset_kind(ds) -> str:
    """``"sweep"``, ``"study"`` or ``"rollout"`` from a dataset's ``format`` attribute."""
    fmt = str(ds.attrs.get("format", ""))
    for kind in PLOT_VARS:
        if fmt.startswith(f"jaxcable-{kind}/"):
            return kind
    raise PlotError(f"format: not a jaxcable dataset (format {fmt!r})", field="format")


def plot_dataset(ds, var: str | None = None, *, sel: dict | None = None, fig=None):
    r"""Draw a dataset the way its kind suggests: a sweep as maps (Figs. 5-6) or lines
    (Fig. 7); a study as its summary, or maps of the clean share or the recovery time; a
    rollout as the panels of Figs. 9, 11-13. ``var`` picks among :data:`PLOT_VARS` (default:
    the first)."""
    kind = dataset_kind(ds)
    var = var or PLOT_VARS[kind][0]
    derivs = tuple(str(v) for v in ds.data_vars if str(v).startswith("d_a_"))
    if var not in PLOT_VARS[kind] + (derivs if kind == "sweep" else ()):
        raise PlotError(
            f"var: a {kind} dataset draws {list(PLOT_VARS[kind])}, not {var!r}", field="var"
        )
    if kind == "rollout":
        return plot_rollout(ds, fig=fig)
    if kind == "study":
        if var == "summary":
            return plot_study_summary(ds, sel=sel, fig=fig)
        if var == "survivability":
            return plot_survivability(ds, sel=sel, fig=fig)
        return plot_study_maps(ds, var, sel=sel, fig=fig)
    if ds.attrs.get("direction_rule") == "line":
        return plot_lines(ds, sel=sel, fig=fig)
    return plot_maps(ds, var, sel=sel, fig=fig)


# --------------------------------------------------------------------------- recovery (Figs. 8-15)

#: The paper's colours: cable/motor 1 blue, 2 red, 3 green, 4 violet; phases blue (nominal),
#: red (connecting path), black (straight line), green (hold).
CABLE_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple")
PHASE_COLOURS = ("tab:blue", "tab:red", "k", "tab:green")
PHASE_NAMES = ("nominal", "connecting path", "straight line", "hold at SP")


def _phase_lines(ax, t, phase):
    for k in np.flatnonzero(np.diff(phase) != 0):
        ax.axvline(t[k], color="0.4", ls="--", lw=0.8)


#: How :func:`plot_motion_laws` draws each limit set: label, line style of the motion, of the
#: limits.
_FIG8_STYLE = {
    "actuator": ("with actuator dynamics", "-", "--"),
    "tension_only": ("tension only", ":", ":"),
}


def plot_motion_laws(traces: dict, fig=None):
    r"""Fig. 8: for each start distance [m] a :class:`~jaxcable.recovery.rollout.LineTrace`:
    distance to the SP, speed and acceleration against time, with the limits. ``traces`` is
    ``{limit set: {distance: trace}}`` with the limit sets ``"actuator"`` (solid motion, dashed
    limits) and ``"tension_only"`` (dotted; :func:`jaxcable.report.figures.recovery_results`),
    or one ``{distance: trace}`` (drawn as with actuator dynamics). Where the limits with
    actuator dynamics admit no acceleration the panels are shaded."""
    if all(not isinstance(v, dict) for v in traces.values()):
        traces = {"actuator": traces}
    sets = [k for k in _FIG8_STYLE if k in traces]
    dists = list(traces[sets[0]])
    fig, axes = _new_figure(fig, len(dists), 3)
    for col, dist in enumerate(dists):
        titles = []
        for key in sets:
            tr = traces[key][dist]
            name, ls, lim_ls = _FIG8_STYLE[key]
            t = np.asarray(tr.t)
            lo, hi, x = np.asarray(tr.lo), np.asarray(tr.hi), np.asarray(tr.x)
            panels = [x, np.asarray(tr.v), np.asarray(tr.a)]
            colour = "k" if key == "actuator" else "tab:green"
            for row, y in enumerate(panels):
                axes[row, col].plot(t, y, color=colour, ls=ls, lw=1.4, label=name)
            ax = axes[2, col]
            ax.plot(t, hi, color="tab:red", ls=lim_ls, lw=1, label=f"a_max, {name}")
            ax.plot(t, lo, color="tab:blue", ls=lim_ls, lw=1, label=f"a_min, {name}")
            finite = np.flatnonzero(np.isfinite(lo))
            bad = np.flatnonzero(~np.isfinite(lo[: finite[-1] + 1])) if finite.size else []
            if len(bad):
                for row in range(3):
                    axes[row, col].axvspan(t[bad[0]], t[bad[-1]], color="0.85", lw=0, zorder=0)
                axes[2, col].text(
                    0.5 * (t[bad[0]] + t[bad[-1]]),
                    0.02,
                    "no admissible\nacceleration\n(" + name + ")",
                    transform=axes[2, col].get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
            beyond = -float(np.min(x))
            extra = f", stop {beyond:.2f} m past SP" if int(tr.scenario) == 3 else ""
            short = "actuator" if key == "actuator" else "tension only"
            titles.append(f"{short}: scenario {int(tr.scenario)}{extra}")
        for row, label in enumerate(
            ("distance to SP [m]", "speed towards SP [m/s]", "acceleration [m/s$^2$]")
        ):
            ax = axes[row, col]
            ax.axhline(0, color="0.6", lw=0.6)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[2, col].set_xlabel("time [s]")
        axes[0, col].set_title(
            f"({'abc'[col % 3]}) start {dist:g} m from the SP\n" + "\n".join(titles), fontsize=8
        )
    axes[0, 0].legend(fontsize=7)
    axes[2, 0].legend(fontsize=6, loc="upper right")
    fig.suptitle(
        "Fig. 8: straight-line motion laws from 0.64 m/s (ideal tracking, exact limits; solid "
        "and dashed: with actuator dynamics, dotted: tension only)",
        fontsize=9,
    )
    return fig


def plot_xy(ds, boundary=None, fig=None):
    r"""Fig. 9: the xy trajectory of a rollout dataset
    (:func:`jaxcable.recovery.dataset.trajectory_dataset`) coloured by phase, with the static
    stability boundary (``boundary = (xs, ys, mask)`` of
    :func:`jaxcable.limits.workspace.slice_mask`)."""
    fig, axes = _new_figure(fig, 1)
    ax = axes[0, 0]
    r, phase = ds["r"].values, ds["phase"].values
    for p, (colour, name) in enumerate(zip(PHASE_COLOURS, PHASE_NAMES, strict=True)):
        sel = phase == p
        if sel.any():
            ax.plot(r[sel, 0], r[sel, 1], ".", ms=2, color=colour, label=name)
    if boundary is not None:
        xs, ys, mask = boundary
        ax.contour(
            xs, ys, mask.T.astype(float), levels=[0.5], colors="k", linestyles="--", linewidths=1
        )
    anchors = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    broken = int(ds.attrs.get("case_broken_cable", 0))
    for i, a in enumerate(anchors):
        style = (
            dict(marker="x", color="red", s=70)
            if i + 1 == broken
            else dict(marker="s", color="k", s=25)
        )
        ax.scatter([a[0]], [a[1]], clip_on=False, **style)
    sp = ds["sp"].values if "sp" in ds else r[-1]
    ax.scatter([sp[0]], [sp[1]], marker="*", s=150, color="white", edgecolors="k", zorder=4)
    ax.set_aspect("equal")
    ax.set_xlim(anchors[:, 0].min() - 0.05, anchors[:, 0].max() + 0.05)
    ax.set_ylim(anchors[:, 1].min() - 0.05, anchors[:, 1].max() + 0.05)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(
        "Fig. 9: trajectory in the xy-plane; dashed: static stability boundary at the SP height",
        fontsize=9,
    )
    return fig


def plot_3d(ds, fig=None):
    r"""Fig. 10: the trajectory in 3-D coloured by phase."""
    from matplotlib.figure import Figure

    fig = fig or Figure(figsize=(6, 5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    r, phase = ds["r"].values, ds["phase"].values
    for p, (colour, name) in enumerate(zip(PHASE_COLOURS, PHASE_NAMES, strict=True)):
        sel = phase == p
        if sel.any():
            ax.plot(r[sel, 0], r[sel, 1], r[sel, 2], ".", ms=2, color=colour, label=name)
    anchors = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    ax.scatter(anchors[:, 0], anchors[:, 1], anchors[:, 2], color="k", marker="s")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 10: end-effector trajectory", fontsize=9)
    return fig


def plot_series(ds, what: str = "r", title: str = "", ax=None, fig=None):
    r"""Figs. 11-15: coordinates (``what="r"``: x red, y green, z blue), cable tensions
    (``"tension"``) or motor torques (``"torque"``; cables blue, red, green, violet) against
    time, with the phase changes dashed."""
    if ax is None:
        fig, axes = _new_figure(fig, 1)
        ax = axes[0, 0]
    t, phase = ds["time"].values, ds["phase"].values
    data = ds[what].values
    if what == "r":
        colours, labels, unit = ("tab:red", "tab:green", "tab:blue"), ("x", "y", "z"), "m"
    else:
        m = data.shape[1]
        colours = [CABLE_COLOURS[i % 4] for i in range(m)]
        name = "cable" if what == "tension" else "motor"
        labels = [f"{name} {i + 1}" for i in range(m)]
        unit = "N" if what == "tension" else "N m"
    for i, (colour, label) in enumerate(zip(colours, labels, strict=True)):
        ax.plot(t, data[:, i], color=colour, lw=1.2, label=label)
    _phase_lines(ax, t, phase)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{ {'r': 'position', 'tension': 'tension', 'torque': 'torque'}[what] } [{unit}]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title(title, fontsize=9)
    return fig if fig is not None else ax.figure


def plot_pair(left, right, what: str, titles: tuple[str, str], suptitle: str, fig=None):
    r"""Two rollouts side by side (Figs. 14-15) with a shared y scale."""
    fig, axes = _new_figure(fig, 2)
    for ax, ds, title in zip(axes[0], (left, right), titles, strict=True):
        plot_series(ds, what, title, ax=ax)
    lims = [ax.get_ylim() for ax in axes[0]]
    for ax in axes[0]:
        ax.set_ylim(min(a for a, _ in lims), max(b for _, b in lims))
    fig.suptitle(suptitle, fontsize=10)
    return fig


def plot_rollout(ds, fig=None):
    r"""A rollout's panels: the xy trajectory (Fig. 9), the coordinates (Fig. 11), the cable
    tensions (Fig. 12) and the motor torques (Fig. 13)."""
    from matplotlib.figure import Figure

    fig = fig or Figure(figsize=(11.5, 7.8), layout="constrained")
    axes = np.asarray(fig.subplots(2, 2, squeeze=False))
    sub_xy = fig.add_subfigure(axes[0, 0].get_subplotspec())
    axes[0, 0].remove()
    plot_xy(ds, fig=sub_xy)
    plot_series(ds, "r", "Fig. 11: coordinates (dashed: phase changes)", ax=axes[0, 1])
    plot_series(ds, "tension", "Fig. 12: cable tensions", ax=axes[1, 0])
    plot_series(ds, "torque", "Fig. 13: motor torques", ax=axes[1, 1])
    summary = decode_attr(ds.attrs, "summary") if "summary" in ds.attrs else {}
    verdict = (
        "clean recovery"
        if summary.get("clean")
        else ("reached the SP, limits hit" if summary.get("reached_sp") else "SP not reached")
    )
    fig.suptitle(f"{ds.attrs.get('case_name', 'rollout')}: {verdict}", fontsize=10)
    return fig


# --------------------------------------------------------------------------- failure studies

#: Violation rates drawn per variant: (label, test on the study dataset).
_RATES = (
    ("clean recovery", lambda d: d.clean),
    ("SP reached", lambda d: d.reached_sp),
    ("torque saturated", lambda d: d.torque_saturated_steps > 0),
    ("tension shortfall", lambda d: d.tension_shortfall_steps > 0),
    ("plant tension out of bounds", lambda d: d.plant_tension_violations > 0),
    ("no admissible acceleration", lambda d: d.line_infeasible_steps > 0),
    ("replans exhausted", lambda d: d.replan_exhausted),
    ("strategy unfinished", lambda d: d.strategy_unfinished),
)
#: The per-phase breakdown of the verdict: (label, test, colour); together they cover every
#: simulated state once.
_BREAKDOWN = (
    ("clean", lambda d: d.clean, "tab:green"),
    ("violated first in the connecting path", lambda d: d.first_violation_phase == 1, "tab:red"),
    ("violated first on the line", lambda d: d.first_violation_phase == 2, "tab:orange"),
    (
        "no violation, SP not reached or timeout",
        lambda d: (d.first_violation_phase == 0) & (d.clean != 1),
        "tab:gray",
    ),
)


def _variant_names(ds) -> list[str]:
    values = ds["planning"].values
    if values.dtype.kind in "iu":
        meanings = str(ds["planning"].attrs.get("flag_meanings", "")).split()
        return [meanings[int(v)] for v in values]
    return [str(v) for v in values]


def _share(d, test) -> float:
    """The share [%] of the simulated states of one variant ``d`` that pass ``test``."""
    sim = np.asarray(d.simulated, float) == 1
    value = np.asarray(test(d), float)[sim]
    return 100 * float(value.mean()) if value.size else float("nan")


def _study(ds, sel):
    ds = select(ds, sel, keep=("planning", "state", "axis"))
    return ds.where(ds.simulated)


def plot_study_summary(ds, *, sel: dict | None = None, fig=None):
    r"""A study at a glance: per planning variant, the share of states with each outcome
    (clean recovery, reached, each violation in the strategy), the per-phase breakdown of the
    verdict (clean, first violated in the connecting path, on the line, neither), and the
    distribution of the recovery time (states whose strategy reached the SP)."""
    ds = _study(ds, sel)
    names = _variant_names(ds)
    fig, axes = _new_figure(fig, 3)
    ax = axes[0, 0]
    width = 0.8 / len(names)
    x = np.arange(len(_RATES))
    n_sim = int(np.asarray(ds.simulated.isel(planning=0).fillna(0).sum()))
    for i, name in enumerate(names):
        d = ds.isel(planning=i)
        rates = [_share(d, test) for _, test in _RATES]
        bars = ax.bar(x + (i - (len(names) - 1) / 2) * width, rates, width, label=name)
        ax.bar_label(bars, fmt="%.0f", fontsize=7)
    ax.set_xticks(x, [label for label, _ in _RATES], rotation=25, ha="right", fontsize=8)
    ax.set_ylabel("share of the failure states [%]")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, title="planning")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(f"outcomes over {n_sim} failure states", fontsize=9)
    ax = axes[0, 1]
    times = [np.asarray(ds.recovery_time_s.isel(planning=i)) for i in range(len(names))]
    finite = np.concatenate([t[np.isfinite(t)] for t in times]) if times else np.array([])
    bins = np.linspace(0, max(float(finite.max()) if finite.size else 1.0, 1e-3), 40)
    for name, t in zip(names, times, strict=True):
        t = t[np.isfinite(t)]
        label = (
            f"{name}: p50 {np.median(t):.2f} s, p95 {np.quantile(t, 0.95):.2f} s"
            if t.size
            else f"{name}: none reached"
        )
        ax.hist(t, bins=bins, histtype="step", lw=1.5, label=label)
    ax.set_xlabel("recovery time after the failure [s]")
    ax.set_ylabel("failure states")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("recovery time (states whose strategy reached the SP)", fontsize=9)
    plot_phase_breakdown(ds, names, ax=axes[0, 2])
    fig.suptitle(f"{ds.attrs.get('study_name', 'study')}: failure study", fontsize=10)
    return fig


def plot_survivability(ds, *, sel: dict | None = None, fig=None):
    r"""Which failures a robot survives: per broken cable, the share of the failure states
    recovered cleanly (bars, per planning variant) with its 95 % Wilson interval (error bars),
    and the share that reached the SP (dots); :func:`~jaxcable.report.comparison.survivability`
    gives the numbers."""
    from jaxcable.stats import wilson_interval

    summary = survivability(select(ds, sel, keep=("planning", "state", "axis")))
    names = list(summary["variants"])
    cables = list(summary["variants"][names[0]])
    if any(isinstance(c, str) for c in cables):
        return _plot_pair_survivability(summary, fig)
    fig, axes = _new_figure(fig, 1)
    ax = axes[0, 0]
    x = np.arange(len(cables))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        rows = summary["variants"][name]
        k = np.array([rows[c]["clean"] for c in cables])
        n = np.array([max(rows[c]["states"], 1) for c in cables])
        lo, hi = np.array([wilson_interval(int(a), int(b)) for a, b in zip(k, n, strict=True)]).T
        share = 100 * k / n
        pos = x + (i - (len(names) - 1) / 2) * width
        bars = ax.bar(pos, share, width, label=f"clean ({name})")
        ax.errorbar(pos, share, yerr=[share - 100 * lo, 100 * hi - share], fmt="none", ecolor="k")
        ax.bar_label(bars, fmt="%.0f", fontsize=7, label_type="center")
        reached = 100 * np.array([rows[c]["reached"] for c in cables]) / n
        ax.plot(pos, reached, "k.", label="SP reached" if i == 0 else None)
    states = sum(summary["variants"][names[0]][c]["states"] for c in cables)
    ax.set_xticks(x, [str(c) for c in cables])
    ax.set_xlabel("broken cable")
    ax.set_ylabel("share of the failure states [%]")
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(
        f"{summary['study']}: survivability by broken cable ({states:,} states, 95 % Wilson)",
        fontsize=9,
    )
    return fig


def _plot_pair_survivability(summary: dict, fig=None):
    r"""Survivability of two failures: per planning variant a triangle of the cable pairs
    (first broken cable down, second across), the clean share in each cell with its Wilson
    interval written under it; rows of one failure are left out of the triangle."""
    from matplotlib.figure import Figure

    from jaxcable.stats import wilson_interval

    names = list(summary["variants"])
    fig = fig or Figure(figsize=(6.4 * len(names), 5.6), layout="constrained")
    _, axes = _new_figure(fig, len(names))
    for ax, name in zip(axes.ravel(), names, strict=False):
        rows = {k: v for k, v in summary["variants"][name].items() if isinstance(k, str)}
        pairs = [tuple(map(int, k.split("-"))) for k in rows]
        m = max(max(p) for p in pairs)
        grid = np.full((m, m), np.nan)
        for (a, b), v in zip(pairs, rows.values(), strict=True):
            if v["states"]:
                grid[a - 1, b - 1] = 100 * v["clean"] / v["states"]
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="RdYlGn")
        for (a, b), v in zip(pairs, rows.values(), strict=True):
            if not v["states"]:
                continue
            lo, hi = wilson_interval(v["clean"], v["states"])
            ax.text(b - 1, a - 1, f"{grid[a - 1, b - 1]:.0f}", ha="center", va="bottom", fontsize=7)
            ax.text(
                b - 1, a - 1, f"[{100 * lo:.0f}, {100 * hi:.0f}]", ha="center", va="top", fontsize=5
            )
        ticks = np.arange(m)
        ax.set_xticks(ticks, [str(i + 1) for i in ticks])
        ax.set_yticks(ticks, [str(i + 1) for i in ticks])
        ax.set_xlabel("second broken cable")
        ax.set_ylabel("first broken cable")
        states = sum(v["states"] for v in rows.values())
        ax.set_title(
            f"{summary['study']} ({name}): clean share per pair [%], {states:,} states, "
            "95 % Wilson",
            fontsize=8,
        )
        fig.colorbar(im, ax=ax, shrink=0.8, label="clean [%]")
    return fig


def plot_phase_breakdown(ds, names=None, *, ax=None):
    r"""Per planning variant, a stacked bar of the verdict by phase: clean recoveries, states
    whose strategy first violated a limit in the connecting path, on the line, and states with
    no violation that did not recover (SP not reached, unfinished, connecting-path timeout)."""
    if ax is None:
        _, axes = _new_figure(None, 1)
        ax = axes[0, 0]
    names = names or _variant_names(ds)
    x = np.arange(len(names))
    bottom = np.zeros(len(names))
    for label, test, colour in _BREAKDOWN:
        shares = np.array([_share(ds.isel(planning=i), test) for i in range(len(names))])
        bars = ax.bar(x, shares, 0.6, bottom=bottom, label=label, color=colour)
        ax.bar_label(bars, fmt="%.0f", label_type="center", fontsize=7)
        bottom += shares
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylabel("share of the failure states [%]")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title("the verdict by phase (the hold is not judged)", fontsize=9)
    return ax.figure


def plot_study_maps(ds, var: str = "clean", *, sel: dict | None = None, bins=(12, 8), fig=None):
    r"""Maps over the failure position (x, y; all heights and velocities pooled in each bin),
    one panel per planning variant and broken set (a cable, or a pair of a two-failure study;
    rows per variant, wrapped after :data:`MAP_COLUMNS` sets): the share of clean recoveries
    (``var="clean"``) or the median recovery time (``"recovery_time"``). The final safe pose
    of each set (a pair's: the one after the second failure) is the white star, the broken
    anchors are crossed; empty bins are grey."""
    import matplotlib as mpl

    ds = _study(ds, sel)
    names = _variant_names(ds)
    broken = np.asarray(ds.broken.values)
    pairs = "broken2" in ds.coords
    second = np.asarray(ds.broken2.values) if pairs else np.zeros_like(broken)
    sets = sorted(set(zip(broken.tolist(), second.tolist(), strict=True)))
    anchors = np.asarray(decode_attr(ds.attrs, "robot")["anchors"])
    lo, hi = anchors[:, :2].min(axis=0), anchors[:, :2].max(axis=0)
    xe, ye = np.linspace(lo[0], hi[0], bins[0] + 1), np.linspace(lo[1], hi[1], bins[1] + 1)
    ncols = min(len(sets), MAP_COLUMNS)
    per_variant = -(-len(sets) // ncols)
    fig, axes = _new_figure(fig, ncols, len(names) * per_variant)
    r = np.asarray(ds.r_fail.values)
    sps = np.asarray((ds.sp2 if pairs else ds.sp).values)
    if var == "clean":
        cmap, vmin, vmax, label = mpl.colormaps["RdYlGn"], 0.0, 100.0, "clean recoveries [%]"
    else:
        cmap, vmin, vmax, label = mpl.colormaps["viridis"], None, None, "median recovery time [s]"
    cmap = cmap.with_extremes(bad="0.85")
    values = []
    for i in range(len(names)):
        d = ds.isel(planning=i)
        v = np.asarray(d.clean, float) * 100 if var == "clean" else np.asarray(d.recovery_time_s)
        values.append(v)
    if var != "clean":
        allv = np.concatenate([v[np.isfinite(v)] for v in values])
        vmin, vmax = (float(allv.min()), float(allv.max())) if allv.size else (0.0, 1.0)
    for row_v in range(len(names)):  # the empty panels of each variant's last row
        for k in range(len(sets), per_variant * ncols):
            axes[row_v * per_variant + k // ncols, k % ncols].set_visible(False)
    for row_v, (name, v) in enumerate(zip(names, values, strict=True)):
        for k, (cable, cable2) in enumerate(sets):
            ax = axes[row_v * per_variant + k // ncols, k % ncols]
            in_set = (broken == cable) & (second == cable2)
            m = in_set & np.isfinite(v)
            ix = np.clip(np.digitize(r[m, 0], xe) - 1, 0, bins[0] - 1)
            iy = np.clip(np.digitize(r[m, 1], ye) - 1, 0, bins[1] - 1)
            grid = np.full(bins, np.nan)
            for a in range(bins[0]):
                for b in range(bins[1]):
                    cell = v[m][(ix == a) & (iy == b)]
                    if cell.size:
                        grid[a, b] = cell.mean() if var == "clean" else np.median(cell)
            im = ax.pcolormesh(xe, ye, grid.T, cmap=cmap, vmin=vmin, vmax=vmax, shading="flat")
            sp = sps[np.flatnonzero(in_set)[0]]
            ax.scatter([sp[0]], [sp[1]], marker="*", s=120, color="white", edgecolors="k")
            ax.scatter(anchors[:, 0], anchors[:, 1], marker="s", s=18, color="k", clip_on=False)
            dead = [cable - 1] + ([cable2 - 1] if cable2 > 0 else [])
            ax.scatter(
                anchors[dead, 0], anchors[dead, 1], marker="x", s=60, color="red", clip_on=False
            )
            ax.set_aspect("equal")
            what = f"cables {cable}-{cable2}" if cable2 > 0 else f"cable {cable}"
            ax.set_title(f"{name}, {what} broken", fontsize=8)
            ax.set_xlabel("x [m]", fontsize=7)
            ax.set_ylabel("y [m]", fontsize=7)
    fig.colorbar(im, ax=axes, label=label, shrink=0.8)
    fig.suptitle(
        f"{ds.attrs.get('study_name', 'study')}: {label} over the failure position", fontsize=10
    )
    return fig


#: Broken sets per row of :func:`plot_study_maps` (28 pairs of an 8-cable robot: 4 rows).
MAP_COLUMNS = 8


def plot_tornado(sens, *, top: int = 8, fig=None):
    r"""A tornado plot of a :class:`~jaxcable.design.Sensitivity`: per metric (one panel
    each), the ``top`` largest elasticities by forward mode (bars) with the central finite
    difference (black ticks); a bar whose two values disagree is hatched."""
    from matplotlib.figure import Figure

    metrics = list(sens.metrics)
    n = len(metrics)
    cols = min(n, 3)
    rows_ = -(-n // cols)
    if fig is None:
        fig = Figure(figsize=(4.6 * cols, 0.45 * top * rows_ + 1.2), layout="constrained")
    axes = fig.subplots(rows_, cols, squeeze=False).reshape(-1)
    for i, metric in enumerate(metrics):
        ax = axes[i]
        el = np.asarray(sens.elasticity[i], float)
        fd = np.asarray(sens.elasticity_fd[i], float)
        order = np.argsort(-np.abs(np.nan_to_num(el)), kind="stable")[:top][::-1]
        ypos = np.arange(len(order))
        colors = ["tab:red" if el[j] > 0 else "tab:blue" for j in order]
        bars = ax.barh(ypos, el[order], color=colors, alpha=0.8)
        for bar, j in zip(bars, order, strict=True):
            if not sens.agree[i, j]:
                bar.set_hatch("//")
        ax.scatter(fd[order], ypos, marker="|", s=120, color="k", zorder=3, label="central FD")
        ax.set_yticks(ypos, [sens.params[j].split(".", 1)[1] for j in order])
        ax.axvline(0.0, color="0.3", lw=0.8)
        ax.set_title(f"{metric} = {float(sens.values[i]):.3g}", fontsize=10)
        ax.set_xlabel("elasticity d log metric / d log param")
        if i == 0:
            ax.legend(loc="lower right", fontsize=8)
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle("sensitivity (bars: forward mode; ticks: finite differences; hatched: disagree)")
    return fig
