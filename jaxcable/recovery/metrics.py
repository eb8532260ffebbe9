r"""The rollout's metrics: one table (:data:`METRICS`) from which the
:class:`Summary`, the study store's variables and their attributes
(:func:`store_variables`) and the docs table (:func:`docs_table`) are made.

A metric is a row: name, dtype, units, the phase it belongs to, how it accumulates over the
control steps (``reduce``) and its definition. The rollout's metric stage
(:func:`jaxcable.recovery.rollout.observe`) gives one value per row and step (rows with
``reduce="final"`` are computed at the end by :func:`jaxcable.recovery.rollout.finalize`);
:func:`accumulate` folds them into the carry by the table alone. **Adding a metric** is a row
here and one line in ``observe`` (or ``finalize``).

Phases (the judging, not the controller): a step after the failure belongs to the phase whose
command it applies: the **connecting** path (the detection delay counts with it), the
**line**, or the **hold**. A row with ``phased=True`` is kept for each of the three apart
(``<name>_connect``, ``<name>_line``, ``<name>_hold``) and for the **strategy**, the connecting
path and the line together (``<name>``): what the verdict (``limits_violated``, ``clean``)
reads. The hold is the controller after the strategy and never enters the verdict.

One tolerance policy (:class:`~jaxcable.recovery.types.Settings` ``limit_tol``, default 1 %):
a limit is violated when a value exceeds it by more than ``limit_tol`` times the limit's range
(torques: ``c_max - c_min``, 0.04 N m on the paper's motors; tensions and force shortfalls:
``tau_max - tau_min``, 0.45 N). Rounding (~1e-12) and one control step of feedback on a
command planned at the limit (measured: 0.0002-0.002 N m) stay below it; sizes (excess,
shortfall, demand) are always reported raw.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Metric",
    "METRICS",
    "PHASE_NAMES",
    "SUMMARY_FIELDS",
    "Summary",
    "metric",
    "GROUPS",
    "init_accumulators",
    "accumulate",
    "unpack",
    "summary_from",
    "store_variables",
    "docs_table",
]

#: The judged phases, in order (index = bucket of :func:`accumulate`).
PHASE_NAMES = ("connect", "line", "hold")
_DTYPES = ("bool", "int", "float")
_REDUCE = ("sum", "max", "min", "latch", "stay", "last", "final")


@dataclasses.dataclass(frozen=True)
class Metric:
    r"""One row of the metrics table.

    Attributes:
        name: the :class:`Summary` field and store variable.
        dtype: ``"bool"``, ``"int"`` (int32; -1 where a study did not simulate the state) or
            ``"float"`` (the robot's float dtype; NaN where not simulated or undefined).
        units: UDUNITS-style units (``"1"`` for counts and flags).
        phase: the phase the value belongs to, for the docs: ``"strategy"`` (and each phase,
            when ``phased``), ``"connect"``, ``"line"``, ``"hold"`` or ``"run"``.
        reduce: over the steps: ``"sum"`` (counts, integrals), ``"max"``, ``"min"``,
            ``"latch"`` (the value at the first step whose flag is set), ``"stay"`` (the time
            since which the flag has held, NaN while it does not), ``"last"`` (the last step's
            value), ``"final"`` (computed at the end of the run).
        definition: one sentence, for the docs and the store's ``long_name``.
        phased: kept per phase (connect, line, hold) and for the strategy (connect + line).
        empty_nan: a min/max over no step is NaN (not +-inf / 0).
        flags: for integer codes, ``(values, meanings)`` (CF ``flag_values``/``flag_meanings``).
    """

    name: str
    dtype: str
    units: str
    phase: str
    reduce: str
    definition: str
    phased: bool = False
    empty_nan: bool = False
    flags: tuple | None = None

    def __post_init__(self):
        assert self.dtype in _DTYPES and self.reduce in _REDUCE, self

    def init(self, dtype):
        """The accumulator before the first step."""
        if self.reduce in ("latch", "stay", "last", "final"):
            v = {"bool": False, "int": 0, "float": np.nan}[self.dtype]
        elif self.reduce == "sum":
            v = 0
        elif self.reduce == "max":
            v = -np.inf if self.empty_nan else 0
        else:
            v = np.inf
        dt = {"bool": bool, "int": jnp.int32, "float": dtype}[self.dtype]
        if self.dtype != "float" and self.reduce in ("max", "min"):
            v = 0
        shape = (len(PHASE_NAMES),) if self.phased else ()
        return jnp.full(shape, v, dt)


def _m(name, dtype, units, phase, reduce, definition, **kw) -> Metric:
    return Metric(name, dtype, units, phase, reduce, " ".join(definition.split()), **kw)


#: The metrics table. Order = the order of the :class:`Summary` fields (phased rows expand
#: to ``name, name_connect, name_line, name_hold``).
METRICS: tuple[Metric, ...] = (
    # --- outcome (the verdict) ---
    _m(
        "reached_sp",
        "bool",
        "1",
        "strategy",
        "final",
        """At the end of the strategy within
       5 mm and 1 cm/s of the SP, the strategy finished and not stopped off the SP
       (replan_exhausted).""",
    ),
    _m(
        "clean",
        "bool",
        "1",
        "strategy",
        "final",
        """A clean recovery: reached_sp, no limit
       violated in the strategy (limits_violated False) and no connecting-path timeout.""",
    ),
    _m(
        "limits_violated",
        "bool",
        "1",
        "strategy",
        "final",
        """In the connecting path or the
       line: a torque saturated (static or speed-dependent bounds), a tension shortfall, a
       plant tension out of bounds (slack and re-tightening peaks included), a step with no
       admissible acceleration, or a connecting-path step whose constraints could not be met
       (beyond limit_tol).""",
    ),
    _m(
        "first_violation_phase",
        "int",
        "1",
        "strategy",
        "final",
        """The strategy's phase in
       which a limit was first violated: 0 none, 1 the connecting path, 2 the line.""",
        flags=((0, 1, 2), "none connecting_path line"),
    ),
    _m(
        "strategy_unfinished",
        "bool",
        "1",
        "strategy",
        "final",
        """The run ended before the
       strategy did (still in the connecting path or with the line's law running): reached_sp
       is then False and the final errors are NaN; lengthen the duration.""",
    ),
    _m(
        "connect_timeout",
        "bool",
        "1",
        "connect",
        "final",
        """The connecting path ran out of
       time (max_connect_s) and the line started anyway.""",
    ),
    _m(
        "replan_exhausted",
        "bool",
        "1",
        "line",
        "final",
        """The end effector stopped off the SP
       with no new law left (max_replans): the strategy stopped there.""",
    ),
    _m(
        "final_position_error_m",
        "float",
        "m",
        "strategy",
        "latch",
        """Distance to the SP at the
       end of the strategy.""",
    ),
    _m(
        "final_speed_m_s",
        "float",
        "m/s",
        "strategy",
        "latch",
        """Speed at the end of the
       strategy.""",
    ),
    _m(
        "recovery_time_s",
        "float",
        "s",
        "run",
        "stay",
        """From the failure to the first time
       after which the end effector stays within 5 mm and 1 cm/s of the SP to the end of the
       run (NaN if not reached_sp).""",
    ),
    _m(
        "strategy_time_s",
        "float",
        "s",
        "strategy",
        "final",
        """From the failure to the end of
       the strategy (NaN if unfinished).""",
    ),
    _m(
        "connecting_path_s",
        "float",
        "s",
        "connect",
        "final",
        """From the detection to the
       start of the line.""",
    ),
    _m(
        "hold_position_error_m",
        "float",
        "m",
        "hold",
        "final",
        """Distance to the SP at the end
       of the run, after the hold (the hold's quality, not the strategy's).""",
    ),
    _m("hold_speed_m_s", "float", "m/s", "hold", "final", """Speed at the end of the run."""),
    # --- limits, per phase ---
    _m(
        "torque_saturated_steps",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps in which a
       live motor's torque demand exceeded [c_min, c_max] by more than limit_tol times the
       range (the command is clipped to the limit).""",
        phased=True,
    ),
    _m(
        "speed_saturated_steps",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps in which a
       live motor's torque demand exceeded its speed-dependent bounds (the torque-speed line
       and power limit at the estimated motor speed; [c_min, c_max] when omega_0 and p_max are
       inf) by more than limit_tol times c_max - c_min (the command is clipped to them).""",
        phased=True,
    ),
    _m(
        "torque_excess_Nm",
        "float",
        "N m",
        "strategy",
        "max",
        """The largest amount by which a
       live motor's torque demand exceeded [c_min, c_max] (raw, before the tolerance).""",
        phased=True,
    ),
    _m(
        "max_torque_demand_Nm",
        "float",
        "N m",
        "strategy",
        "max",
        """The largest |torque| a live
       motor was asked for, before the clip.""",
        phased=True,
    ),
    _m(
        "tension_clipped_steps",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps with commanded
       tensions clipped to [tau_min, tau_max] (any clip, however small).""",
        phased=True,
    ),
    _m(
        "tension_shortfall_N",
        "float",
        "N",
        "strategy",
        "max",
        """The largest force the clipped
       commanded tensions missed (raw).""",
        phased=True,
    ),
    _m(
        "tension_shortfall_steps",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps whose force
       shortfall exceeded limit_tol times the tension range.""",
        phased=True,
    ),
    _m(
        "plant_tension_violations",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps with a live
       plant tension, at any substep, outside [tau_min, tau_max] by more than limit_tol times
       the range (a slack cable and a re-tightening peak included).""",
        phased=True,
    ),
    _m(
        "slack_steps",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps in which a live cable was
       slack at any substep.""",
        phased=True,
    ),
    _m(
        "retightenings",
        "int",
        "1",
        "strategy",
        "sum",
        """Control steps in which a slack live
       cable snapped taut again.""",
        phased=True,
    ),
    _m(
        "retightening_peak_N",
        "float",
        "N",
        "strategy",
        "max",
        """The largest live plant
       tension in the 20 ms after a re-tightening (NaN if none).""",
        phased=True,
        empty_nan=True,
    ),
    _m(
        "min_live_tension_N",
        "float",
        "N",
        "strategy",
        "min",
        """The smallest live plant
       tension (every substep).""",
        phased=True,
        empty_nan=True,
    ),
    _m(
        "max_live_tension_N",
        "float",
        "N",
        "strategy",
        "max",
        """The largest live plant tension
       (every substep).""",
        phased=True,
        empty_nan=True,
    ),
    _m(
        "limit_excess",
        "float",
        "1",
        "strategy",
        "max",
        """The largest excess over its
       tolerance of a torque (static and speed-dependent bounds, live motors), the commanded
       force's shortfall or a live plant tension (every substep), as a share of the limit's
       range: positive exactly where one of them is violated (torque_saturated_steps,
       speed_saturated_steps, tension_shortfall_steps, plant_tension_violations); negative,
       the closest approach (the margin the design surrogate smooths, docs/design.md).""",
        phased=True,
        empty_nan=True,
    ),
    # --- phase-specific ---
    _m(
        "connect_failed_steps",
        "int",
        "1",
        "connect",
        "sum",
        """Connecting-path steps whose
       constraints (tension and, with actuator dynamics, torque limits) could not be met.""",
    ),
    _m(
        "connect_fallback_steps",
        "int",
        "1",
        "connect",
        "sum",
        """Connecting-path steps of the
       iterative method where no rotation passed and the exact torque-aware fallback force,
       within the limits, was applied (not a violation).""",
    ),
    _m(
        "line_infeasible_steps",
        "int",
        "1",
        "line",
        "sum",
        """Line steps at points with no
       admissible acceleration.""",
    ),
    _m(
        "planner_clipped_steps",
        "int",
        "1",
        "line",
        "sum",
        """Line steps whose law asked for
       more than the limits (the command clipped to them).""",
    ),
    _m(
        "scenario",
        "int",
        "1",
        "line",
        "final",
        """The worst scenario met on the line
       (Fig. 4).""",
        flags=((1, 2, 3, 4), "feasible brake_to_p overshoot_and_return stopped_short"),
    ),
    _m("replans", "int", "1", "line", "final", """New laws after the first."""),
    # --- the run ---
    _m(
        "lcp_residual",
        "float",
        "1",
        "run",
        "max",
        """The largest relative violation of the
       plant's LCP conditions.""",
    ),
    _m(
        "tracking_cost",
        "float",
        "m2 s",
        "run",
        "sum",
        """int |r - r_SP|^2 dt after the failure
       (a term of the design objective).""",
    ),
    _m(
        "torque_excess_cost",
        "float",
        "N2 m2 s",
        "run",
        "sum",
        """int sum_live (demand beyond
       [c_min, c_max])^2 dt after the failure.""",
    ),
    _m(
        "shortfall_cost",
        "float",
        "N2 s",
        "run",
        "sum",
        """int (tension shortfall)^2 dt after
       the failure.""",
    ),
    _m(
        "slack_cost",
        "float",
        "N2 s",
        "run",
        "sum",
        """int sum_live (tau_min - tau)_+^2 dt of
       the plant tensions after the failure.""",
    ),
)

_BY_NAME = {m.name: m for m in METRICS}
assert len(_BY_NAME) == len(METRICS)


def metric(name: str) -> Metric:
    """The table row of ``name`` (a phased field ``<row>_<phase>`` gives its row)."""
    if name in _BY_NAME:
        return _BY_NAME[name]
    base, _, ph = name.rpartition("_")
    if ph in PHASE_NAMES and base in _BY_NAME and _BY_NAME[base].phased:
        return _BY_NAME[base]
    raise KeyError(name)


def _fields() -> tuple[str, ...]:
    out = []
    for m in METRICS:
        out.append(m.name)
        if m.phased:
            out.extend(f"{m.name}_{p}" for p in PHASE_NAMES)
    return tuple(out)


#: Every :class:`Summary` field, in order.
SUMMARY_FIELDS = _fields()


def _summary_doc() -> str:
    lines = [
        "The metrics of a rollout, made from the table :data:`jaxcable.recovery.metrics."
        "METRICS` (docs/recovery.md has it as a table). They judge the **strategy** (the "
        "connecting path and the line), not the hold controller after it. Counts are control "
        "steps after the failure; NaN where an event did not happen.",
        "",
    ]
    for m in METRICS:
        extra = " (also ``_connect``, ``_line``, ``_hold``)" if m.phased else ""
        lines.append(f"    {m.name} [{m.units}]{extra}: {m.definition}")
    return "\n".join(lines)


Summary = NamedTuple("Summary", [(f, jax.Array) for f in SUMMARY_FIELDS])
Summary.__doc__ = _summary_doc()
Summary.__module__ = __name__


def _group(m: Metric) -> str:
    """The accumulator group of a non-final row: rows that fold alike share one array."""
    return f"{m.reduce}:{m.dtype}:{'phased' if m.phased else 'run'}"


#: The non-final rows by accumulator group, in table order (``group -> rows``). The rollout
#: carries one ``(rows,)`` array per group, and per phase for a phased group (:func:`_keys`):
#: 14 arrays instead of 31, each folded by one ``where``. (The metric update still costs
#: ~25 % of a rollout's steady time on XLA:CPU: BENCHMARKS.md.)
GROUPS: dict[str, tuple[Metric, ...]] = {}
for _m in METRICS:
    if _m.reduce != "final":
        GROUPS.setdefault(_group(_m), ())
        GROUPS[_group(_m)] += (_m,)
del _m


def _keys(g: str) -> tuple[str, ...]:
    """The carry's arrays of group ``g``: one per phase for a phased group."""
    return tuple(f"{g}:{p}" for p in PHASE_NAMES) if g.endswith(":phased") else (g,)


def init_accumulators(dtype) -> dict:
    """The accumulators of every non-final row before the first step (one sample), packed by
    group (:data:`GROUPS`), a phased group as one ``(rows,)`` array per phase (a ``(rows, 3)``
    array per sample was laid out batch-major and transposed at every step);
    :func:`unpack` gives them by row."""
    return {
        k: jnp.stack([m.init(dtype)[..., 0] if m.phased else m.init(dtype) for m in rows])
        for g, rows in GROUPS.items()
        for k in _keys(g)
    }


def unpack(acc: dict) -> dict:
    """The packed accumulators by row name (one sample): a phased row as ``(3,)``."""
    out = {}
    for g, rows in GROUPS.items():
        keys = _keys(g)
        for i, m in enumerate(rows):
            parts = [acc[k][i] for k in keys]
            out[m.name] = jnp.stack(parts, -1) if m.phased else parts[0]
    return out


def accumulate(acc: dict, obs: dict, bucket, counted) -> dict:
    r"""Fold one step's observations into the packed accumulators (one sample).

    ``obs[name]``: the step's value of every non-final row (``latch``/``stay`` rows give
    ``(value, flag)``); ``bucket``: the step's phase index in :data:`PHASE_NAMES`;
    ``counted``: the step is judged at all (after the failure). A ``stay`` row's value is the
    time at the end of the step."""
    names = {m.name for rows in GROUPS.values() for m in rows}
    assert set(obs) == names, sorted(set(obs) ^ names)
    out = {}
    for g, rows in GROUPS.items():
        reduce, dtype = rows[0].reduce, acc[_keys(g)[0]].dtype
        if reduce in ("latch", "stay"):
            a = acc[g]
            value = jnp.stack([jnp.asarray(obs[m.name][0], dtype) for m in rows])
            flag = jnp.stack([jnp.asarray(obs[m.name][1]) for m in rows]) & counted
            unset = jnp.isnan(a) if rows[0].dtype == "float" else ~a
            if reduce == "latch":
                out[g] = jnp.where(flag & unset, value, a)
            else:
                out[g] = jnp.where(flag, jnp.where(unset, value, a), _unset_value(a))
            continue
        x = jnp.stack([jnp.asarray(obs[m.name]).astype(dtype) for m in rows])
        if reduce == "last":
            out[g] = x
            continue
        for i, k in enumerate(_keys(g)):
            a = acc[k]
            on = counted & (bucket == i) if rows[0].phased else counted
            if reduce == "sum":
                out[k] = a + jnp.where(on, x, 0).astype(dtype)
            elif reduce == "max":
                out[k] = jnp.where(on, jnp.maximum(a, x), a)
            else:
                out[k] = jnp.where(on, jnp.minimum(a, x), a)
    return out


def reset_latches(acc: dict, on) -> dict:
    r"""The packed accumulators with every ``latch`` row unset where ``on`` (one sample): a
    strategy that starts again (a second failure) is judged at the end of its new run."""
    out = dict(acc)
    for g, rows in GROUPS.items():
        if rows[0].reduce == "latch":
            a = acc[g]
            unset = (
                jnp.full_like(a, jnp.nan) if jnp.issubdtype(a.dtype, jnp.floating) else a & False
            )
            out[g] = jnp.where(on, unset, a)
    return out


def _unset_value(a):
    return jnp.full_like(a, jnp.nan) if jnp.issubdtype(a.dtype, jnp.floating) else a


def _strategy(m: Metric, a):
    """A phased accumulator's strategy value (the connecting path and the line together)."""
    c, line = a[..., 0], a[..., 1]
    if m.reduce == "sum":
        return c + line
    return jnp.maximum(c, line) if m.reduce == "max" else jnp.minimum(c, line)


def summary_from(acc: dict, final: dict) -> Summary:
    r"""The :class:`Summary` from the accumulators by row (:func:`unpack`; phase axis last:
    ``(..., 3)``) and the ``final`` rows (computed by the rollout)."""
    finals = {m.name for m in METRICS if m.reduce == "final"}
    assert finals <= set(final) <= set(_BY_NAME), sorted(finals ^ set(final))
    out = {}
    for m in METRICS:
        if m.reduce == "final":
            out[m.name] = final[m.name]
            continue
        a = final.get(m.name, acc[m.name])
        if m.phased:
            vals = [_strategy(m, a)] + [a[..., i] for i in range(len(PHASE_NAMES))]
            names = [m.name] + [f"{m.name}_{p}" for p in PHASE_NAMES]
        else:
            vals, names = [a], [m.name]
        for n, v in zip(names, vals, strict=True):
            if m.empty_nan:
                v = jnp.where(jnp.isinf(v), jnp.nan, v)
            out[n] = v
    return Summary(**out)


def store_variables(float_dtype=np.float64) -> dict[str, tuple[np.dtype, object, dict]]:
    r"""``name -> (dtype, fill, attrs)`` of every :class:`Summary` field as a study store
    variable: bools (False where not simulated), int32 (-1), floats (NaN)."""
    out = {}
    for name in SUMMARY_FIELDS:
        m = metric(name)
        phase = name[len(m.name) + 1 :] if name != m.name else m.phase
        attrs = {"long_name": m.definition, "units": m.units, "phase": phase}
        if m.dtype == "bool":
            out[name] = (np.dtype(bool), False, attrs)
        elif m.dtype == "int":
            # -1 where not simulated (no missing_value attribute: readers would mask to floats).
            attrs["comment"] = "-1: not simulated"
            if m.flags is not None:
                attrs["flag_values"] = list(m.flags[0])
                attrs["flag_meanings"] = m.flags[1]
            out[name] = (np.dtype(np.int32), -1, attrs)
        else:
            out[name] = (np.dtype(float_dtype), np.nan, attrs)
    return out


def docs_table() -> str:
    """The metrics table as Markdown (docs/recovery.md; a test checks the docs are it)."""
    rows = [
        "| metric | dtype | units | phase | over the steps | definition |",
        "|---|---|---|---|---|---|",
    ]
    for m in METRICS:
        phase = "strategy; also per phase (`_connect`, `_line`, `_hold`)" if m.phased else m.phase
        rows.append(
            f"| `{m.name}` | {m.dtype} | {m.units} | {phase} | {m.reduce} | {m.definition} |"
        )
    return "\n".join(rows) + "\n"
