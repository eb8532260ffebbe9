r"""The straight-line path to the safe pose (paper sections 3.2-3.3), as an online planner.

Along the line from its start ``r_L`` towards the SP (unit direction ``d``, length ``L``) the
progress is ``s = (r - r_L) . d`` and the speed ``s' = v . d``. The motion law is the
fifth-degree polynomial of eq. 23 from ``(s, s', s'') = (0, v0, a0)`` to ``(L, 0, 0)`` in a time
``T``. As the paper says, ``a0`` is the largest acceleration allowed at half the distance, and
``T`` is the duration of the "accelerate at ``a0``, then brake at ``-a0``" law over ``L``
(:func:`bang_bang_time`).

"Firstly" (the paper's word): :func:`line_plan_checked` then tests the law against the limits at
``samples`` points (at the law's own position and speed) and, if it violates them, tries longer
``T`` and gentler ``a0`` and keeps the fastest law that respects them: our reading of "firstly
set", which the paper does not spell out. If none does, the first law is used and the
scenarios below handle it.

The acceleration limits ``[lo, hi]`` along ``d`` (:func:`jaxcable.limits_kernel`) depend on the
position and the velocity. The planner evaluates them at every control step at the *measured*
speed along ``d`` and at the measured position rounded down along the line to
``resolution`` (0: the position itself; the paper's "resolution" of Fig. 8), and runs the three
scenarios of Fig. 4 as a state machine (:class:`LineState`, updated by :func:`line_step`):

* mode ``FOLLOW``: command the polynomial's acceleration (plus feedback on its position and
  speed). If it stays within the limits to the end, that is scenario 1. A command above ``hi``
  is clipped to ``hi``.
* a command below ``lo`` switches to mode ``BRAKE``: the acceleration is ``lo`` (the strongest
  braking allowed there) until the point ``P`` where braking at the constant ``lo(P)`` stops the
  end effector exactly at the SP (``s'^2 / (2 |lo|) >= L - s``); from ``P`` a new polynomial
  reaches the SP in ``2 (L - s) / s'``, the time of that constant-deceleration stop
  (scenario 2). That last polynomial (mode ``FINAL``) is followed with its command clipped to
  the limits: it is not re-planned (the paper: it follows a feasible constant-deceleration law).
* if the SP is passed while braking, mode ``OVERSHOOT`` keeps braking at ``lo`` until the end
  effector stops, then plans a new line from there back to the SP (scenario 3), at most
  ``max_replans`` times; the scenario recorded is the worst one met.

Where no braking is possible (``lo >= 0``) the end effector cannot stop on the line: the state
machine keeps ``lo`` and the rollout reports the SP not reached, never an exception.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.model.vectors import mdot, safe_sqrt

__all__ = [
    "quintic",
    "quintic_eval",
    "bang_bang_time",
    "LineState",
    "line_plan",
    "SearchLimits",
    "search_limits",
    "line_step",
    "line_advance",
    "line_replan",
    "LineStep",
    "Mode",
    "Scenario",
    "FOLLOW",
    "BRAKE",
    "OVERSHOOT",
    "FINAL",
    "line_plan_checked",
    "line_direction",
]


class Mode(enum.IntEnum):
    """The planner's state-machine mode (usable in ``jnp.where``)."""

    FOLLOW = 0  # follow the current quintic (scenario 1 while it stays within the limits)
    BRAKE = 1  # brake at the lower limit until the point P (scenario 2)
    OVERSHOOT = 2  # passed the SP: brake until stopped, then a new line back (scenario 3)
    FINAL = 3  # the last quintic from P to the SP


class Scenario(enum.IntEnum):
    """The worst of the three scenarios of Fig. 4 met on the line."""

    FEASIBLE = 1  # the planned quintic respects the limits to the SP
    BRAKE_TO_P = 2  # brake at the limit to P, then the last law to the SP
    OVERSHOOT_AND_RETURN = 3  # the SP is passed while braking: stop and come back
    # Not one of Fig. 4's: braking stopped before the SP (the point P was never met), then a
    # new line forward. Ranked above 3 as the worst outcome (the strategy lost its plan).
    STOPPED_SHORT = 4


FOLLOW, BRAKE, OVERSHOOT, FINAL = Mode.FOLLOW, Mode.BRAKE, Mode.OVERSHOOT, Mode.FINAL
#: A final polynomial that ends further than this past the SP [m] counts as an overshoot.
OVERSHOOT_TOL = 5e-3
#: The point P: a constant deceleration of sv^2 / (2 D) would stop at the SP; the paper's new
#: polynomial from P (starting at the braking limit lo, lasting 2 D / sv) has its deepest
#: deceleration within lo only if |lo| >= 1.4 sv^2 / (2 D) (with exactly sv^2/(2D) it would dip
#: to 1.375 times the limit: a(tau) = (sv/T)(-1 + 3 tau - 12 tau^2 + 10 tau^3)). We therefore
#: take P where P_MARGIN sv^2 / (2 D) <= |lo|: a deviation that makes the paper's claim that the
#: last section is feasible true for constant limits.
P_MARGIN = 1.4
#: Candidate durations whose laws :func:`line_plan_checked` checks per iteration of its search
#: (every ``a0`` of each). In a batch rollout's planning events (1,024 paper-case states) a
#: search took 28 one-law iterations per block of events on average (a fifth of the searches
#: found no admissible law and checked all 40; most others stopped at the second duration),
#: and an iteration's fixed cost (a few kernels over a block of 8 samples) was ~a third of a
#: one-law iteration's. Two durations (8 laws) per iteration measured fastest (``/tmp``
#: micro-benchmark, 8 samples): 0.55x the time of a law at a time where none is admissible
#: (4 laws 0.61x, 20 laws 0.51x), 1.0x where the second duration's first law is. With the
#: rollout's planning blocks of 2 (``rollout.PLAN_BLOCK``), 1, 3 and 5 durations ran within
#: the machine's noise of 2 (``benchmarks/rollout_rate.py``).
DURATIONS_PER_CHECK = 2
#: Added to the longest candidate duration of :func:`line_plan_checked` [s].
T_EXTRA = 2.0
#: Smallest a0 [m/s^2] used to size T when the limit at half distance is not positive.
A0_FLOOR = 0.1


def quintic(x0, v0, a0, xT, T):
    r"""Coefficients ``c_0..c_5`` of ``x(t) = sum c_k t^k`` with ``x(0), x'(0), x''(0) = x0,
    v0, a0`` and ``x(T), x'(T), x''(T) = xT, 0, 0`` (eq. 23)."""
    h = xT - x0
    T2 = T * T
    T3 = T2 * T
    c3 = (20 * h - (12 * v0) * T - (3 * a0) * T2) / (2 * T3)
    c4 = (-30 * h + (16 * v0) * T + (3 * a0) * T2) / (2 * T3 * T)
    c5 = (12 * h - (6 * v0) * T - a0 * T2) / (2 * T3 * T2)
    return jnp.stack([x0, v0, a0 / 2, c3, c4, c5])


def quintic_eval(c, t):
    r"""``(x, x', x'')`` of the polynomial ``c`` at time ``t``."""
    x = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))))
    v = c[1] + t * (2 * c[2] + t * (3 * c[3] + t * (4 * c[4] + t * 5 * c[5])))
    a = 2 * c[2] + t * (6 * c[3] + t * (12 * c[4] + t * 20 * c[5]))
    return x, v, a


def bang_bang_time(L, v0, a):
    r"""Duration of "accelerate at ``a`` then brake at ``-a``" from speed ``v0`` to rest over
    the distance ``L`` (``a > 0``); if even braking at once overshoots (``v0^2/2a > L``), the
    constant-deceleration stop ``2 L / v0``."""
    a = jnp.maximum(a, A0_FLOOR)
    disc = jnp.maximum(v0 * v0 / 2 + a * L, 0.0)
    t1 = (-v0 + jnp.sqrt(disc)) / a
    v_safe = jnp.where(v0 > 1e-9, v0, 1.0)
    return jnp.where(t1 >= 0, 2 * t1 + v0 / a, 2 * L / v_safe)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LineState:
    r"""The planner's state: the line (``origin`` (3,), unit ``d`` (3,), ``length``), the
    current polynomial (``coeffs`` (6,) in ``s``, start time ``t0``, duration ``T``), the
    ``mode``, the number of ``replans`` and the worst ``scenario`` (1, 2, 3) met."""

    origin: jax.Array
    d: jax.Array
    length: jax.Array
    coeffs: jax.Array
    t0: jax.Array
    T: jax.Array
    mode: jax.Array
    replans: jax.Array
    scenario: jax.Array


def line_direction(r, sp) -> tuple[jax.Array, jax.Array]:
    r"""``(d, length)`` of the line from ``r`` to ``sp``: the unit direction (``(1, 0, 0)``
    for a line of zero length) and the distance. The one definition of a line's direction: the
    limits a plan's search evaluates at its start are those of its first step
    (:func:`search_limits`, :func:`line_advance`'s ``limits``)."""
    vec = sp - r
    n2 = mdot(vec, vec)
    length = safe_sqrt(n2)
    d = jnp.where(n2 > 0, vec / jnp.where(length > 0, length, 1.0), jnp.array([1.0, 0, 0]))
    return d, length


def line_plan(r, v, sp, t, a0, *, replans=0, scenario=Scenario.FEASIBLE) -> LineState:
    r"""A new line from ``r`` to ``sp`` and its polynomial from the speed ``v . d`` with the
    initial acceleration ``a0`` (the limit at half distance; the caller evaluates it)."""
    d, length = line_direction(r, sp)
    v0 = mdot(v, d)
    T = jnp.maximum(bang_bang_time(length, v0, a0), 1e-3)
    zero = jnp.zeros((), r.dtype)
    coeffs = quintic(zero, v0, a0, length, T)
    return LineState(
        origin=r,
        d=d,
        length=length,
        coeffs=coeffs,
        t0=jnp.asarray(t, r.dtype),
        T=T,
        mode=jnp.asarray(FOLLOW),
        replans=jnp.asarray(replans),
        scenario=jnp.asarray(scenario),
    )


class SearchLimits(NamedTuple):
    r"""The limits a plan's search starts from, along the line from ``r`` to the SP: ``lo0``,
    ``hi0`` at ``r`` and the upper limit ``a_mid`` at half the distance (the paper's ``a0``)."""

    lo0: jax.Array
    hi0: jax.Array
    a_mid: jax.Array


def search_limits(limits_fn, r, v, sp) -> SearchLimits:
    r"""The :class:`SearchLimits` of a plan from ``r`` at ``v`` to ``sp``: the start and the
    half-way point in one vmapped evaluation, so that a program holds one copy of the limits
    kernel for both (each copy is a few thousand instructions, times the planning variants).
    The batch rollout evaluates them once per plan, gives them to :func:`line_plan_checked`
    and the start's to the new line's first step (:func:`line_advance`'s ``limits``: the same
    point, direction and velocity)."""
    d, _ = line_direction(r, sp)
    lo, hi = jax.vmap(lambda p: limits_fn(p, d, v))(jnp.stack([r, 0.5 * (r + sp)]))
    return SearchLimits(lo0=lo[0], hi0=hi[0], a_mid=hi[1])


def _search(limits_fn, r, v, sp, t, candidates, samples, replans, scenario, limits):
    """The candidates of :func:`line_plan_checked` and the check of one law."""
    lo0, hi0, a_mid = search_limits(limits_fn, r, v, sp) if limits is None else limits
    a0 = jnp.where(jnp.isfinite(a_mid), a_mid, A0_FLOOR)
    start_ok = jnp.isfinite(lo0)

    def clip(a):
        return jnp.where(start_ok, jnp.clip(a, lo0, jnp.maximum(hi0, lo0)), a)

    base = line_plan(r, v, sp, t, clip(a0), replans=replans, scenario=scenario)
    a0s = jnp.stack([clip(a0), clip(0.5 * a0), clip(0.0 * a0), jnp.where(start_ok, lo0, 0.0)])
    v0 = mdot(v, base.d)
    t_stop = jnp.where(v0 > 1e-6, 2 * base.length / jnp.where(v0 > 1e-6, v0, 1.0), base.T)
    t_hi = 3.0 * jnp.maximum(base.T, t_stop) + T_EXTRA
    Ts = base.T * (t_hi / base.T) ** (jnp.arange(candidates, dtype=r.dtype) / (candidates - 1))
    frac = jnp.linspace(0.0, 1.0, samples, dtype=r.dtype)

    def check(a_init, T):
        c = quintic(jnp.zeros((), r.dtype), v0, a_init, base.length, T)
        x, xv, xa = quintic_eval(c, frac * T)
        # The check is a yes or no: no derivative flows through it (stopping the gradient of
        # its 16 limit evaluations keeps the derivative programs small: the search's 640 did
        # not need one).
        x, xv, xa = (jax.lax.stop_gradient(y) for y in (x, xv, xa))
        pts = base.origin[None, :] + x[:, None] * jax.lax.stop_gradient(base.d)[None, :]
        d_check = jax.lax.stop_gradient(base.d)
        lo, hi = jax.vmap(lambda p, s_: limits_fn(p, d_check, s_ * d_check))(pts, xv)
        ok = jnp.isfinite(lo) & (xa >= lo - 1e-6) & (xa <= hi + 1e-6)
        # A law that passes the SP and comes back is not a stop at the SP (scenario 3).
        ok = ok & (x <= base.length + 1e-6)
        return jnp.all(ok), c

    return base, a0s, Ts, check


def _chosen(base, found, coeffs, T):
    # No admissible law: start braking at the limit (mode BRAKE, the paper's "set equal to the
    # minimum limit"), then P or the overshoot, rather than the paper's first law.
    return dataclasses.replace(
        base,
        coeffs=jnp.where(found, coeffs, base.coeffs),
        T=jnp.where(found, T, base.T),
        mode=jnp.where(found, FOLLOW, BRAKE),
        scenario=jnp.where(found, base.scenario, jnp.maximum(base.scenario, Scenario.BRAKE_TO_P)),
    )


def line_plan_checked(
    limits_fn,
    r,
    v,
    sp,
    t,
    *,
    candidates=10,
    samples=16,
    replans=0,
    scenario=Scenario.FEASIBLE,
    limits: SearchLimits | None = None,
) -> tuple[LineState, jax.Array]:
    r""":func:`line_plan` with the limits test and the search of the module docstring.
    ``limits_fn(r, d, v) -> (lo, hi)`` gives the limits along ``d`` (NaN where infeasible).

    Candidates: ``a0`` in (the paper's limit at half distance, half of it, 0, the strongest
    braking at the start), each clipped into the start's limits, times ``candidates`` values of
    ``T`` spaced geometrically from ``T_bb`` (the bang-bang time of the paper's ``a0``) to three
    times the longer of ``T_bb`` and the constant-deceleration stop ``2 L / v0``, plus
    ``T_EXTRA`` (so that starts from rest, where ``T_bb`` is short, get slow laws too). The
    shortest ``T`` whose law respects the limits at ``samples`` points wins (ties: the earlier
    ``a0``). Returns ``(state, feasible)``; if no candidate is feasible, the state starts in
    mode ``BRAKE`` (the acceleration at its lower limit) with the paper's first law kept for
    reference. ``limits``: the :func:`search_limits` of this plan, if already evaluated.

    The candidates are checked in that order (shortest ``T`` first, then ``a0``), and the
    first admissible one wins. A ``lax.while_loop`` checks :data:`DURATIONS_PER_CHECK`
    durations per iteration (the laws of every ``a0`` of each: ``8 * samples`` limit
    evaluations) and stops at the first iteration that holds an admissible law; the first of
    them in the order is chosen, so the choice is that of checking one law at a time. Where no
    law is admissible the loop checks all ``4 * candidates * samples`` points. Under
    ``jax.vmap`` the loop runs until every sample of the batch has found its law (the others'
    results are kept). One check in the program, whatever the number of candidates:
    each call site of the limits kernel is a few thousand instructions, times the planning
    variants. The search is a yes or no: only the chosen law's polynomial carries a derivative
    (the loop's own inputs are stopped), so ``jax.grad`` goes through the plan."""
    base, a0s, Ts, check = _search(
        limits_fn, r, v, sp, t, candidates, samples, replans, scenario, limits
    )
    n_a = a0s.shape[0]
    a0s_s, Ts_s = jax.lax.stop_gradient(a0s), jax.lax.stop_gradient(Ts)
    per = DURATIONS_PER_CHECK

    def body(carry):
        it, _, _ = carry
        # This iteration's durations; past the last one (``candidates`` not a multiple of
        # ``per``), the last again: it comes after itself in the order, so it never wins.
        j = jnp.minimum(it * per + jnp.arange(per, dtype=jnp.int32), candidates - 1)
        # T-major (every a0 of a T, then the next), as one law at a time would check them.
        a_k, T_k = jnp.tile(a0s_s, per), jnp.repeat(Ts_s[j], n_a)
        ok = jax.vmap(lambda a, T: check(a, T)[0])(a_k, T_k)
        return it + 1, jnp.any(ok), it * (per * n_a) + jnp.argmax(ok).astype(jnp.int32)

    def more(carry):
        it, found, _ = carry
        return (it * per < candidates) & ~found

    zero = jnp.zeros((), jnp.int32)
    _, found, k = jax.lax.while_loop(more, body, (zero, jnp.zeros((), bool), zero))
    k = jnp.where(found, k, 0)  # the admissible law (none: the paper's, kept for reference)
    i, j = k % n_a, k // n_a
    c = quintic(jnp.zeros((), r.dtype), mdot(v, base.d), a0s[i], base.length, Ts[j])
    return _chosen(base, found, c, Ts[j]), found


class LineStep(NamedTuple):
    r"""The outcome of one control step along the line (:func:`line_advance`).

    ``state``: the planner state after the step; ``a_along``: the commanded acceleration along
    ``state.d``; ``done``: the line is finished (the law's time is over); ``lo``, ``hi``: the
    limits used (NaN where infeasible); ``replan``: the end effector stopped off the SP and a
    new line from rest is due (:func:`line_replan` applies it); ``exhausted``: it stopped, but
    the budget of new laws is spent (the caller stops the strategy there); ``clipped``: the
    law's command was clipped to the limits."""

    state: LineState
    a_along: jax.Array
    done: jax.Array
    lo: jax.Array
    hi: jax.Array
    replan: jax.Array
    exhausted: jax.Array
    clipped: jax.Array


def line_advance(
    state: LineState, r, v, t, sp, limits_fn, *, resolution, kp, kd, max_replans, limits=None
):
    r"""One control step along the line, without planning: a new line from rest, when one is
    due, is left to the caller (``replan`` in the result; :func:`line_replan`), so that a batch
    plans only for the samples that need it.

    Args:
        state: the planner state.
        r, v: measured position and velocity (3,).
        t: time [s].
        sp: the safe pose.
        limits_fn: ``(r, d, v) -> (lo, hi)``, the acceleration limits along ``d``.
        resolution: positions are rounded down along the line to this step [m] for the limits
            (0: exact).
        kp, kd: feedback gains on the polynomial's position and speed [1/s^2, 1/s].
        max_replans: bound on new polynomials (the point P's and the ways back).
        limits: ``(lo, hi)`` at ``r`` along ``state.d`` at ``v``, if already evaluated (the
            first step of a line planned from ``r`` at ``v``: its start, where the rounding
            along the line moves nothing; :func:`search_limits` has them), else None.

    Returns:
        :class:`LineStep`.
    """
    s = mdot(r - state.origin, state.d)
    s_q = jnp.where(
        resolution > 0, jnp.floor(s / jnp.where(resolution > 0, resolution, 1.0)) * resolution, s
    )
    if limits is None:
        lo, hi = limits_fn(r + (s_q - s) * state.d, state.d, v)
    else:
        lo, hi = limits
    sv = mdot(v, state.d)
    feasible = jnp.isfinite(lo) & jnp.isfinite(hi)
    lo_ = jnp.where(feasible, lo, 0.0)
    hi_ = jnp.where(feasible, hi, 0.0)
    tau = jnp.clip(t - state.t0, 0.0, state.T)
    x, xv, xa = quintic_eval(state.coeffs, tau)
    a_des = xa + kp * (x - s) + kd * (xv - sv)
    remaining = state.length - s

    follow = state.mode == FOLLOW
    final = state.mode == FINAL
    brake = state.mode == BRAKE
    over = state.mode == OVERSHOOT
    too_low = feasible & (a_des < lo_)
    # FOLLOW -> BRAKE when the law asks for more braking than allowed.
    start_brake = follow & too_low
    braking = brake | start_brake
    # BRAKE: the point P, from which a constant deceleration within the limit stops at the SP
    # (with the margin P_MARGIN, see there) -> new polynomial over the time of that stop, 2D/sv.
    sv_safe = jnp.where(sv > 1e-9, sv, 1.0)
    d_safe = jnp.where(remaining > 1e-9, remaining, 1.0)
    at_p = braking & (lo_ < -1e-9) & (sv > 1e-9) & (remaining > 1e-9)
    at_p = at_p & (P_MARGIN * sv * sv / (2 * d_safe) <= -lo_)
    t_stop = 2 * remaining / sv_safe
    new_p = quintic(s, sv, lo_, state.length, jnp.maximum(t_stop, 1e-3))
    passed = ((braking & ~at_p) & (remaining <= 0)) | (
        final & (remaining < -OVERSHOOT_TOL) & (sv > 0)
    )
    # OVERSHOOT: brake until stopped, then a new line back to the SP (scenario 3). Braking that
    # stops short of the SP (P never met) also gets a new line, forward: not one of Fig. 4's
    # scenarios (STOPPED_SHORT).
    stopped = (over | passed | (braking & ~at_p)) & (sv <= 0)
    short = stopped & ~over & ~passed
    can_replan = state.replans < max_replans

    mode = jnp.where(start_brake, BRAKE, state.mode)
    mode = jnp.where(at_p, FINAL, mode)
    mode = jnp.where(passed, OVERSHOOT, mode)
    scenario = jnp.where(
        start_brake | braking, jnp.maximum(state.scenario, Scenario.BRAKE_TO_P), state.scenario
    )
    scenario = jnp.where(
        passed | over, jnp.maximum(scenario, Scenario.OVERSHOOT_AND_RETURN), scenario
    )
    scenario = jnp.where(short, jnp.maximum(scenario, Scenario.STOPPED_SHORT), scenario)
    new_state = dataclasses.replace(
        state,
        coeffs=jnp.where(at_p, new_p, state.coeffs),
        t0=jnp.where(at_p, t, state.t0),
        T=jnp.where(at_p, jnp.maximum(t_stop, 1e-3), state.T),
        mode=mode,
        scenario=scenario,
        replans=state.replans + at_p.astype(state.replans.dtype),
    )
    above = feasible & (a_des > hi_)
    a_follow = jnp.where(feasible, jnp.minimum(a_des, hi_), a_des)
    a_along = jnp.where(follow & ~too_low, a_follow, lo_)
    a_final = jnp.clip(a_des, lo_, jnp.maximum(hi_, lo_))
    a_along = jnp.where(final, a_final, a_along)
    clipped = (follow & ~too_low & above) | (final & feasible & (a_final != a_des))
    # No admissible acceleration here (an infeasible point): nothing can respect the limits;
    # the law's command is used and the caller counts the step (``lo`` is NaN).
    a_along = jnp.where(~feasible & (follow | final), a_des, a_along)
    a_along = jnp.where(at_p, quintic_eval(new_p, 0.0)[2], a_along)
    settled = (new_state.mode == FOLLOW) | (new_state.mode == FINAL)
    done = settled & (t - new_state.t0 >= new_state.T)
    return LineStep(
        state=new_state,
        a_along=a_along,
        done=done,
        lo=lo,
        hi=hi,
        replan=stopped & can_replan,
        exhausted=stopped & ~can_replan,
        clipped=clipped & ~at_p,
    )


def line_replan(step: LineStep, plan: LineState, t) -> LineStep:
    r"""Apply a new line from rest (``plan``: :func:`line_plan_checked` at the stop, ``v = 0``)
    to a step whose ``replan`` is set: its own initial acceleration (within the limits by
    construction) is the command, and the law counts as a replan."""
    # The scenario of the stop (3, or STOPPED_SHORT) was recorded by line_advance.
    state = dataclasses.replace(
        plan,
        replans=step.state.replans + 1,
        scenario=jnp.maximum(plan.scenario, step.state.scenario),
    )
    settled = (state.mode == FOLLOW) | (state.mode == FINAL)
    return step._replace(
        state=state,
        a_along=2.0 * state.coeffs[2],
        done=settled & (t - state.t0 >= state.T),
        replan=jnp.zeros_like(step.replan),
        clipped=jnp.zeros_like(step.clipped),
    )


def line_step(
    state: LineState,
    r,
    v,
    t,
    sp,
    limits_fn,
    *,
    resolution,
    kp,
    kd,
    max_replans,
    back_plan: LineState | None = None,
):
    r"""One control step along the line, planning the way back itself when it is due
    (:func:`line_advance` then :func:`line_replan`; single-sample use: under ``jax.vmap`` its
    ``lax.cond`` plans at every step, which the batch rollout avoids).

    ``back_plan``: the plan from rest at ``r`` to use if a new line is due (None: planned here).
    When the budget of new laws is spent at a stop, the line is ``done`` (the caller holds).

    Returns:
        ``(new_state, a_along, done, lo, hi)``.
    """
    step = line_advance(
        state, r, v, t, sp, limits_fn, resolution=resolution, kp=kp, kd=kd, max_replans=max_replans
    )

    def plan_back():
        plan = back_plan
        if plan is None:
            plan = line_plan_checked(limits_fn, r, v * 0, sp, t)[0]
        return line_replan(step, plan, t)

    step = jax.lax.cond(step.replan, plan_back, lambda: step)
    return step.state, step.a_along, step.done | step.exhausted, step.lo, step.hi
