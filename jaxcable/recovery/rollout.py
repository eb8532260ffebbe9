r"""The recovery strategy end to end: one closed-loop rollout over a batch of failure states
(paper section 4).

:func:`rollout` ``(robot, cases, settings)`` runs robot, actuators and controller for a batch of
failure cases (leading axis ``B``) with a ``lax.scan`` over control steps (``rate`` Hz) and an
inner ``lax.scan`` over ``substeps`` plant steps per control period
(:mod:`jaxcable.recovery.plant`; torques held between control steps). :func:`simulate` is the
same rollout on a batch of one, with the time series; :func:`simulate_batch` is the batch path
without time series, sharded over the local devices. One code path: a batch's results are the
single runs' results.

**Batch-native.** Everything that happens at every step is a single-sample function,
``jax.vmap``-ed over the batch. What happens at events runs only for the samples whose event
fired (:func:`jaxcable.batching.masked_map`: gathered into a small block, evaluated, scattered
back; nothing at all on a step where no sample needs it):

* planning a line (:func:`~jaxcable.recovery.planner.line_plan_checked`: up to 642 limit
  evaluations): when the connecting path ends, and when the end effector stopped off the SP;
* the connecting path (the LP of eq. 18 or the iterative method): while a sample is in it;
* the plant's exact LCP by enumeration: only where the warm-started taut set of the previous
  substep is no longer the solution (:func:`~jaxcable.recovery.plant.plant_tensions_warm`).

Phases (``phase`` in the time series, :class:`~jaxcable.recovery.types.Phase`): NOMINAL,
CONNECTING (the connecting path), LINE (the straight line), HOLD (holding after the line).

* **Nominal** (before the failure is detected): the end effector follows the paper's blue line,
  ``r(t) = r_fail + v_fail (t - t_fail)`` at constant velocity, with PD feedback. Tension
  distribution for the redundant 4-cable robot: the tensions closest to the middle of
  ``[tau_min, tau_max]`` that produce the commanded force (``tau = tau_mid + S^+ (w - S
  tau_mid)``, the minimum-norm correction; unique when three cables are live), clipped to the
  bounds.
* **Failure** at ``t_fail``: the broken cable's tension drops to zero and its motor is decoupled
  with zero torque, in the plant at once; the controller learns it ``detection_delay`` later.
* **Connecting path** (:mod:`jaxcable.recovery.connecting`, LP or the paper's iterative method)
  until the speed orthogonal to the direction of the SP is below ``connect_threshold``, or
  ``max_connect_s`` has passed (then the line starts anyway and ``connect_timeout`` is set).
* **Straight line** (:mod:`jaxcable.recovery.planner`) from the position at the end of the
  connecting path, with lateral PD feedback that keeps the end effector on the line. When the
  end effector stops off the SP and the budget of new laws (``max_replans``) is spent, the
  strategy stops there (``replan_exhausted``): the hold then keeps the stop point, not the SP.
* **Hold**: PD on the SP (or on the stop point, above): not part of the strategy, and not
  judged (:class:`~jaxcable.recovery.types.Summary`).

Every phase yields a commanded acceleration ``a`` (eq. 24: the line's acceleration along ``d``
in the absolute frame); tensions from the distribution above, and motor torques from eq. 7 with
``l'' = -u . a' - u' . v``, where ``a' = (S tau)/m + g`` is the acceleration the tensions
actually give. Commands are clipped to their limits before they reach the plant (tensions to
``[tau_min, tau_max]``, torques to ``[c_min, c_max]``), and every clip after the failure is
counted and sized in the summary: the tension clip by the force it fails to give
(``tension_shortfall_N``), the torque clip by the unclipped demand (``max_torque_demand_Nm``,
``torque_excess_Nm``).

Sensing (section 4.1): encoders give the motor angles and speeds; the controller gets the
position by direct kinematics of the live cables' lengths
(:func:`jaxcable.model.kinematics.direct_kinematics`, warm-started at the last estimate) and
the velocity from the motor speeds by least squares on ``l' = -S^T v``.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.batching import default_block, masked_map
from jaxcable.limits.api import limits_kernel
from jaxcable.model.kinematics import direct_kinematics, unit_vectors
from jaxcable.model.robot import CableRobot
from jaxcable.model.vectors import (
    matvec,
    mdot,
    rany,
    rmax,
    rnanmax,
    rnanmin,
    solve3,
    vecmat,
    weighted_gram,
)
from jaxcable.recovery.connecting import Connect, connect_iterative, connect_lp, moving_frame
from jaxcable.recovery.planner import (
    LineState,
    LineStep,
    line_advance,
    line_plan,
    line_plan_checked,
    line_plan_first,
    line_replan,
    line_step,
)
from jaxcable.recovery.plant import (
    PlantState,
    plant_accelerations,
    plant_integrate,
    plant_tensions_exact,
    plant_tensions_warm,
    rest_state,
)
from jaxcable.recovery.types import (
    REACHED_POS,
    REACHED_SPEED,
    FailureCase,
    Phase,
    Settings,
    Summary,
    Trajectory,
)

__all__ = [
    "rollout",
    "simulate",
    "simulate_batch",
    "line_rollout",
    "LineTrace",
    "DEFAULT_SETTINGS",
    "PLANT_TENSION_TOL",
    "SHORTFALL_TOL",
    "RETIGHT_WINDOW_S",
]

#: The defaults of :class:`Settings` (the paper case's strategy and simulation).
DEFAULT_SETTINGS = Settings()
#: A live plant tension outside ``[tau_min - tol, tau_max + tol]`` [N] after the failure is a
#: violation: the plant's tensions follow the commanded ones to within the constraint
#: stabilisation's transients, which stay well below 0.5 N on the paper case.
PLANT_TENSION_TOL = 0.5
#: A commanded force that clipped tensions miss by more than this [N] is a violation (the
#: force shortfall is always reported; below this it is the feedback terms asking slightly more
#: than the cables give at a bound).
SHORTFALL_TOL = 0.5
#: After a slack cable snaps taut again, the constraint stabilisation (``stab_omega``) catches
#: it with a tension peak that is an artefact of the model, not a command (shared/PAPER-NOTES):
#: plant tensions in this window [s] after a re-tightening are reported separately
#: (``retightening_peak_N``), not as violations.
RETIGHT_WINDOW_S = 0.02


class _BatchLast(NamedTuple):
    """The fields of a batch of :class:`FailureCase` with the batch axis last."""

    r_fail: jax.Array
    v_fail: jax.Array
    t_fail: jax.Array
    sp: jax.Array
    broken: jax.Array


class _Metrics(NamedTuple):
    clipped: jax.Array  # control steps after the failure with commanded tensions clipped
    shortfall: jax.Array  # largest force the clipped tensions missed [N]
    saturated: jax.Array  # control steps with a live motor's torque demand beyond its limits
    demand: jax.Array  # largest |c| demanded (before the clip) by a live motor [N m]
    excess: jax.Array  # largest amount of a torque demand beyond [c_min, c_max] [N m]
    violations: jax.Array  # control steps with a live plant tension outside its bounds
    retight: jax.Array  # re-tightening events of live cables after the failure
    retight_peak: jax.Array  # largest live tension in the windows after re-tightenings [N]
    connect_failed: jax.Array  # connecting-path steps whose constraints could not be met
    infeasible: jax.Array  # line steps with no admissible acceleration
    planner_clipped: jax.Array  # line steps with the law's command clipped to the limits
    min_tau: jax.Array
    max_tau: jax.Array
    lcp_res: jax.Array  # largest relative sign violation of the plant's LCP solutions
    end_err: jax.Array  # at the end of the strategy (the line) [m]
    end_speed: jax.Array  # [m/s]
    t_in: jax.Array  # start of the current stay within the tolerance of the SP [s] (NaN)
    # The smooth costs (time integrals after the failure; jaxcable.design.objectives).
    j_track: jax.Array  # int |r - sp|^2 dt [m^2 s]
    j_torque: jax.Array  # int sum_live (demand beyond [c_min, c_max])^2 dt [N^2 m^2 s]
    j_short: jax.Array  # int (tension shortfall)^2 dt [N^2 s]
    j_slack: jax.Array  # int sum_live (tau_min - tau)_+^2 dt, plant tensions [N^2 s]


class _Carry(NamedTuple):
    plant: PlantState
    taut: jax.Array  # (m,) the plant's taut set at the last substep (warm start)
    r_est: jax.Array
    phase: jax.Array
    line: LineState
    t_line: jax.Array
    t_hold: jax.Array
    hold_target: jax.Array
    exhausted: jax.Array
    timeout: jax.Array
    since_retight: jax.Array  # control steps since the last re-tightening
    met: _Metrics


def _distribute(robot, r, a, alive):
    r"""Tensions for the force ``m (a - g)`` closest to the middle of the bounds (live cables):
    ``(tau unclipped, tau clipped, force shortfall [N], its square [N^2])``."""
    u, _ = unit_vectors(robot.anchors, r)  # rows: the columns of S (eq. 1)
    mid = 0.5 * (robot.tau_min + robot.tau_max) * alive
    w = robot.mass * (a - robot.gravity)
    corr = solve3(weighted_gram(alive, u), w - vecmat(mid, u))
    tau = mid + alive * matvec(u, corr)
    lo, hi = robot.tau_min * alive, robot.tau_max * alive
    clipped = jnp.clip(tau, lo, hi)
    short = w - vecmat(clipped * alive, u)
    sq = mdot(short, short)
    # A sqrt whose derivative at 0 is 0, not 0 * inf = NaN (no shortfall is the usual case).
    return tau, clipped, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)) * (sq > 0), sq


def _torques(robot, r, v, a, tau):
    r"""Eq. 7 with ``l'' = -u . a - u' . v`` (the commanded acceleration), unclipped."""
    u, length = unit_vectors(robot.anchors, r)
    uv = matvec(u, v)
    lddot = -matvec(u, a) + (mdot(v, v) - uv * uv) / length  # -u'.v = |v_perp|^2 / l
    return robot.jm / robot.rho * lddot - robot.b / robot.rho * uv - robot.rho * tau


def _velocity(robot, r, omega, alive):
    """Least-squares velocity from the motor speeds: ``-S^T v = rho omega`` (live cables)."""
    u, _ = unit_vectors(robot.anchors, r)
    return solve3(weighted_gram(alive, u), -vecmat(robot.rho * omega * alive, u))


def _limits_fn(robot, broken, settings):
    def lim(r, d, v):
        out = limits_kernel(
            robot, r, d, v, broken, actuator=settings.actuator, method=settings.limits_method
        )
        return out.a_min, out.a_max

    return lim


def _connect_fn(robot, settings):
    if settings.connect == "lp":
        return partial(connect_lp, robot, actuator=settings.actuator)
    return partial(connect_iterative, robot, angles=settings.angles, actuator=settings.actuator)


def _init(robot, case: FailureCase, settings: Settings):
    """The carry at t = 0 and the calibration lengths for one case."""
    m = robot.n_cables
    dtype = robot.anchors.dtype
    r_start = case.r_fail - case.v_fail * case.t_fail
    plant0, l0 = rest_state(robot, r_start, case.v_fail)
    nan = jnp.asarray(jnp.nan, dtype)
    zero_i = jnp.zeros((), jnp.int32)
    zero = jnp.zeros((), dtype)
    met = _Metrics(
        clipped=zero_i,
        shortfall=zero,
        saturated=zero_i,
        demand=zero,
        excess=zero,
        violations=zero_i,
        retight=zero_i,
        retight_peak=zero,
        connect_failed=zero_i,
        infeasible=zero_i,
        planner_clipped=zero_i,
        min_tau=jnp.asarray(jnp.inf, dtype),
        max_tau=jnp.asarray(-jnp.inf, dtype),
        lcp_res=zero,
        end_err=nan,
        end_speed=nan,
        t_in=nan,
        j_track=zero,
        j_torque=zero,
        j_short=zero,
        j_slack=zero,
    )
    line0 = line_plan(r_start, case.v_fail, case.sp, zero, jnp.ones((), dtype))
    carry = _Carry(
        plant=plant0,
        taut=jnp.ones(m, dtype),
        r_est=r_start,
        phase=jnp.asarray(Phase.NOMINAL, jnp.int32),
        line=line0,
        t_line=nan,
        t_hold=nan,
        hold_target=case.sp,
        exhausted=jnp.zeros((), bool),
        timeout=jnp.zeros((), bool),
        since_retight=jnp.asarray(1 << 20, jnp.int32),
        met=met,
    )
    return carry, l0


class _Sensed(NamedTuple):
    r_est: jax.Array
    v_est: jax.Array
    phase: jax.Array
    v_perp: jax.Array
    end_connect: jax.Array
    timeout: jax.Array


def _sense(robot, settings, case, l0, carry: _Carry, t) -> _Sensed:
    """Sensing and the phase transitions that do not need a plan (one sample)."""
    m = robot.n_cables
    dtype = robot.anchors.dtype
    detected = t >= case.t_fail + settings.detection_delay
    alive_c = jnp.where(detected, (jnp.arange(m) != case.broken).astype(dtype), 1.0)
    st = carry.plant
    lengths = l0 + robot.rho * st.theta
    r_est = direct_kinematics(
        robot.anchors, lengths, alive_c, gravity=robot.gravity, r0=carry.r_est, iterations=3
    )
    v_est = _velocity(robot, r_est, st.omega, alive_c)
    phase = jnp.where((carry.phase == Phase.NOMINAL) & detected, Phase.CONNECTING, carry.phase)
    _, _, _, v_perp = moving_frame(r_est, v_est, case.sp)
    since = t - (case.t_fail + settings.detection_delay)
    connecting = phase == Phase.CONNECTING
    reached = connecting & (v_perp < settings.connect_threshold)
    timeout = connecting & ~reached & (since >= settings.max_connect_s)
    return _Sensed(r_est, v_est, phase, v_perp, reached | timeout, timeout)


def _line_kwargs(settings):
    return dict(
        resolution=settings.limits_resolution,
        kp=settings.kp_line,
        kd=settings.kd_line,
        max_replans=settings.max_replans,
    )


#: The batch axis of every array inside the rollout: last, so that every per-sample scalar of
#: the batch (a cable's tension, a coordinate) is one contiguous row. With the batch first,
#: per-cable slices of ``(B, m)`` arrays were strided and the fused loops ran ~2x slower on
#: XLA:CPU (measured on this machine).
BATCH = -1


def _vm(f):
    """``f`` (one sample) over the batch axis of every argument and result."""
    return jax.vmap(f, in_axes=BATCH, out_axes=BATCH)


class _Transition(NamedTuple):
    phase: jax.Array  # after this step
    phase_cmd: jax.Array  # whose command this step uses (before the switch to HOLD)
    line: LineState
    t_line: jax.Array
    t_hold: jax.Array
    hold_target: jax.Array
    exhausted: jax.Array  # the replan budget ran out at this step
    to_hold: jax.Array
    in_line: jax.Array


def _step(robot, settings, block, cases, l0, carry: _Carry, k, record: bool):
    r"""One control step of the whole batch (batch axis last everywhere)."""
    m = robot.n_cables
    dtype = robot.anchors.dtype
    dt = 1.0 / settings.rate
    h = dt / settings.substeps
    t = k * dt
    stab = settings.stab_omega
    kwargs = _line_kwargs(settings)

    sensed = _vm(lambda c, l, cr: _sense(robot, settings, c, l, cr, t))(cases, l0, carry)

    # The line for every sample (cheap: one limit evaluation each), then the planning pass only
    # for the samples whose event fired: the connecting path ended (plan from the measured
    # velocity, then advance the new line) or the end effector stopped off the SP (plan from
    # rest at the stop). At most one plan per sample and step: a line that just started does
    # not also re-plan at that step.
    def advance(case, line, s: _Sensed):
        lim = _limits_fn(robot, case.broken, settings)
        step = line_advance(line, s.r_est, s.v_est, t, case.sp, lim, **kwargs)
        need = s.end_connect | ((s.phase == Phase.LINE) & step.replan)
        return step, need

    adv, need = _vm(advance)(cases, carry.line, sensed)

    # Planning in two passes: the paper's law first (18 limit evaluations); the full search
    # (642) only where that law is not admissible. Where it is, it is what the search returns.
    def plan_first(case, s: _Sensed):
        lim = _limits_fn(robot, case.broken, settings)
        v_plan = jnp.where(s.end_connect, s.v_est, 0.0 * s.v_est)
        return line_plan_first(lim, s.r_est, v_plan, case.sp, t)

    def plan_full(case, s: _Sensed):
        lim = _limits_fn(robot, case.broken, settings)
        v_plan = jnp.where(s.end_connect, s.v_est, 0.0 * s.v_est)
        return line_plan_checked(lim, s.r_est, v_plan, case.sp, t)

    no_plan = (carry.line, jnp.zeros(need.shape, bool))
    plan, ok = masked_map(plan_first, need, (cases, sensed), no_plan, block, axis=BATCH)
    plan, _ = masked_map(plan_full, need & ~ok, (cases, sensed), (plan, ok), block, axis=BATCH)

    def event(case, s: _Sensed, adv_: LineStep, plan_: LineState):
        lim = _limits_fn(robot, case.broken, settings)
        started = line_advance(plan_, s.r_est, s.v_est, t, case.sp, lim, **kwargs)
        back = line_replan(adv_, plan_, t)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(s.end_connect, a, b), started, back)

    lout = masked_map(event, need, (cases, sensed, adv, plan), adv, block, axis=BATCH)

    def transition(cr: _Carry, s: _Sensed, lo: LineStep) -> _Transition:
        phase = jnp.where(s.end_connect, Phase.LINE, s.phase)
        in_line = phase == Phase.LINE
        exhausted = in_line & lo.exhausted
        to_hold = in_line & (lo.done | lo.exhausted)
        return _Transition(
            phase=jnp.where(to_hold, Phase.HOLD, phase),
            phase_cmd=phase,
            line=jax.tree_util.tree_map(lambda a, b: jnp.where(in_line, a, b), lo.state, cr.line),
            t_line=jnp.where(s.end_connect, t, cr.t_line),
            t_hold=jnp.where(to_hold & jnp.isnan(cr.t_hold), t, cr.t_hold),
            hold_target=jnp.where(exhausted, s.r_est, cr.hold_target),
            exhausted=exhausted,
            to_hold=to_hold,
            in_line=in_line,
        )

    tr = _vm(transition)(carry, sensed, lout)

    # The connecting path, for the samples in it (after this step's transitions).
    connecting = tr.phase == Phase.CONNECTING
    connect = _connect_fn(robot, settings)
    batch = connecting.shape[0]
    default = Connect(
        force=jnp.zeros((3, batch), dtype),
        tau=jnp.zeros((m, batch), dtype),
        ok=jnp.ones((batch,), bool),
        angle=jnp.zeros((batch,), dtype),
    )
    # Many samples connect at once (failures at one time): larger blocks for this pass.
    conn = masked_map(
        lambda c, s: connect(s.r_est, s.v_est, c.sp, c.broken),
        connecting,
        (cases, sensed),
        default,
        min(8 * block, batch),
        axis=BATCH,
    )

    def command(case, s: _Sensed, tr_: _Transition, a_along, cn):
        failed = t >= case.t_fail
        detected = t >= case.t_fail + settings.detection_delay
        alive_after = (jnp.arange(m) != case.broken).astype(dtype)
        alive_p = jnp.where(failed, alive_after, 1.0)
        alive_c = jnp.where(detected, alive_after, 1.0)
        r_est, v_est, ln = s.r_est, s.v_est, tr_.line
        r_ref = case.r_fail + case.v_fail * (t - case.t_fail)
        a_nom = settings.kp * (r_ref - r_est) + settings.kd * (case.v_fail - v_est)
        off = r_est - ln.origin - mdot(r_est - ln.origin, ln.d) * ln.d
        v_off = v_est - mdot(v_est, ln.d) * ln.d
        a_line = a_along * ln.d - settings.kp_line * off - settings.kd_line * v_off
        a_hold = settings.kp * (tr_.hold_target - r_est) - settings.kd * v_est
        ph_cmd, ph = tr_.phase_cmd, tr_.phase
        a = jnp.select(
            [ph_cmd == Phase.NOMINAL, ph_cmd == Phase.CONNECTING, ph == Phase.LINE],
            [a_nom, cn.force / robot.mass, a_line],
            a_hold,
        )
        tau_raw, tau_cmd, shortfall, short_sq = _distribute(robot, r_est, a, alive_c)
        use_conn = (ph == Phase.CONNECTING) & cn.ok
        tau_cmd = jnp.where(use_conn, cn.tau, tau_cmd)
        clipped = ~use_conn & rany(jnp.abs(tau_raw - tau_cmd) > 1e-6)
        shortfall = jnp.where(use_conn, 0.0, shortfall)
        short_sq = jnp.where(use_conn, 0.0, short_sq)
        # The acceleration the (clipped) tensions give: the torques of eq. 7 are computed for
        # it, so that the plant's tensions follow the commanded ones instead of fighting them.
        u_est, _ = unit_vectors(robot.anchors, r_est)
        a_ach = vecmat(alive_c * tau_cmd, u_est) / robot.mass + robot.gravity
        demand = _torques(robot, r_est, v_est, a_ach, tau_cmd)
        live_motor = alive_c * alive_p > 0
        beyond = jnp.maximum(robot.c_min - demand, demand - robot.c_max)
        sat = rany(live_motor & (beyond > 1e-9))
        c = jnp.clip(demand, robot.c_min, robot.c_max) * alive_c * alive_p
        return _Command(
            a, c, alive_p, clipped, shortfall, short_sq, sat, demand, beyond, live_motor
        )

    cmd = _vm(command)(cases, sensed, tr, lout.a_along, conn)

    # Plant substeps: the warm-started LCP for everyone, the exact enumeration only where the
    # taut set changed.
    def warm(st, c_, l_, alive, taut_prev):
        return plant_tensions_warm(robot, st, c_, l_, alive, stab, taut_prev)

    def exact(st, c_, l_, alive):
        return plant_tensions_exact(robot, st, c_, l_, alive, stab)

    def advance_plant(case, st, c_, tau, taut, taut_prev, res, res_max, retight):
        rdd, thdd = plant_accelerations(robot, st, c_, tau)
        st = plant_integrate(st, rdd, thdd, h)
        live = (t >= case.t_fail) & (jnp.arange(m) != case.broken)
        retight = retight | rany(live & (taut > 0) & (taut_prev == 0))
        return st, jnp.maximum(res_max, res), retight

    def sub(sc, _):
        st, taut_prev, res_max, retight = sc
        tau, taut, ok, res = _vm(warm)(st, cmd.c, l0, cmd.alive_p, taut_prev)
        tau, taut, res = masked_map(
            exact, ~ok, (st, cmd.c, l0, cmd.alive_p), (tau, taut, res), block, axis=BATCH
        )
        st, res_max, retight = _vm(advance_plant)(
            cases, st, cmd.c, tau, taut, taut_prev, res, res_max, retight
        )
        return (st, taut, res_max, retight), (tau, taut)

    init = (carry.plant, carry.taut, carry.met.lcp_res, jnp.zeros((batch,), bool))
    (st, taut, lcp_res, retight), (taus, tauts) = jax.lax.scan(
        sub, init, None, length=settings.substeps
    )

    def metrics(
        case,
        cr: _Carry,
        st_,
        taus_,
        lo: LineStep,
        cm: _Command,
        tr_: _Transition,
        in_connect,
        cn_ok,
        rt,
        res,
    ):
        met = cr.met
        failed_ = t >= case.t_fail
        live_after = failed_ & (jnp.arange(m) != case.broken)
        since = jnp.where(rt, 0, jnp.minimum(cr.since_retight + 1, 1 << 20))
        in_window = since * dt < RETIGHT_WINDOW_S
        tau_live = jnp.where(live_after[None, :], taus_, jnp.nan)  # (substeps, m)
        bad = (tau_live < robot.tau_min[None, :] - PLANT_TENSION_TOL) | (
            tau_live > robot.tau_max[None, :] + PLANT_TENSION_TOL
        )
        bad = failed_ & rany(rany(bad)) & ~in_window
        live_tau = jnp.where(live_after, tau_live, -jnp.inf)
        peak = jnp.where(in_window & failed_, rnanmax(rnanmax(live_tau)), -jnp.inf)
        tau_ok = jnp.where(in_window, jnp.nan, tau_live)
        err = jnp.sqrt(mdot(st_.r - case.sp, st_.r - case.sp))
        speed = jnp.sqrt(mdot(st_.v, st_.v))
        inside = failed_ & (err < REACHED_POS) & (speed < REACHED_SPEED)
        t_in = jnp.where(inside, jnp.where(jnp.isnan(met.t_in), t + dt, met.t_in), jnp.nan)
        ended = tr_.to_hold & jnp.isnan(met.end_err)
        counted = cm.live_motor & failed_
        # The line's clips and infeasible points count while the line commands (not at the
        # step where it hands over to the hold).
        counting_line = (tr_.phase_cmd == Phase.LINE) & ~tr_.to_hold
        # Smooth costs: plain sums of squares (no max, no count), so that their derivatives
        # are those of the path. Plant tensions below tau_min (slack or nearly) over the
        # substeps; torque demand beyond the limits of the live motors.
        wait = jnp.where(failed_, dt, 0.0)
        below = jnp.maximum(robot.tau_min[None, :] - taus_, 0.0)
        slack = jnp.sum(jnp.where(live_after[None, :], below * below, 0.0)) / taus_.shape[0]
        over = jnp.where(counted, jnp.maximum(cm.beyond, 0.0), 0.0)
        new = _Metrics(
            clipped=met.clipped + (failed_ & cm.clipped),
            shortfall=jnp.maximum(met.shortfall, jnp.where(failed_, cm.shortfall, 0.0)),
            saturated=met.saturated + (failed_ & cm.sat),
            demand=jnp.maximum(met.demand, rmax(jnp.where(counted, jnp.abs(cm.demand), 0.0))),
            excess=jnp.maximum(
                met.excess, rmax(jnp.where(counted, jnp.maximum(cm.beyond, 0.0), 0.0))
            ),
            violations=met.violations + bad,
            retight=met.retight + rt,
            retight_peak=jnp.maximum(met.retight_peak, peak),
            connect_failed=met.connect_failed + (in_connect & ~cn_ok),
            infeasible=met.infeasible + (counting_line & ~jnp.isfinite(lo.lo)),
            planner_clipped=met.planner_clipped + (counting_line & lo.clipped),
            min_tau=jnp.fmin(met.min_tau, rnanmin(rnanmin(tau_ok))),
            max_tau=jnp.fmax(met.max_tau, rnanmax(rnanmax(tau_ok))),
            lcp_res=res,
            end_err=jnp.where(ended, err, met.end_err),
            end_speed=jnp.where(ended, speed, met.end_speed),
            t_in=t_in,
            j_track=met.j_track + wait * mdot(st_.r - case.sp, st_.r - case.sp),
            j_torque=met.j_torque + wait * jnp.sum(over * over),
            j_short=met.j_short + wait * cm.short_sq,
            j_slack=met.j_slack + wait * slack,
        )
        return new, since

    met, since = _vm(metrics)(
        cases, carry, st, taus, lout, cmd, tr, connecting, conn.ok, retight, lcp_res
    )
    new = _Carry(
        plant=st,
        taut=taut,
        r_est=sensed.r_est,
        phase=tr.phase,
        line=tr.line,
        t_line=tr.t_line,
        t_hold=tr.t_hold,
        hold_target=tr.hold_target,
        exhausted=carry.exhausted | tr.exhausted,
        timeout=carry.timeout | (sensed.timeout & sensed.end_connect),
        since_retight=since,
        met=met,
    )
    if not record:
        return new, None
    nan = jnp.asarray(jnp.nan, dtype)
    out = Trajectory(
        t=jnp.broadcast_to(t + dt, (batch,)),
        r=st.r,
        v=st.v,
        r_est=sensed.r_est,
        tau=taus[-1],
        c=cmd.c,
        a_cmd=cmd.a,
        phase=tr.phase,
        lo=jnp.where(tr.in_line, lout.lo, nan),
        hi=jnp.where(tr.in_line, lout.hi, nan),
        v_perp=sensed.v_perp,
        taut=tauts[-1] > 0,
    )
    return new, out


class _Command(NamedTuple):
    a: jax.Array
    c: jax.Array
    alive_p: jax.Array
    clipped: jax.Array
    shortfall: jax.Array
    short_sq: jax.Array
    sat: jax.Array
    demand: jax.Array
    beyond: jax.Array
    live_motor: jax.Array


def _summary(robot, cases: FailureCase, settings: Settings, last: _Carry) -> Summary:
    met = last.met
    t_detect = cases.t_fail + settings.detection_delay
    reached = (met.end_err < REACHED_POS) & (met.end_speed < REACHED_SPEED) & ~last.exhausted
    violated = (
        (met.saturated > 0)
        | (met.shortfall > SHORTFALL_TOL)
        | (met.violations > 0)
        | (met.infeasible > 0)
        | (met.connect_failed > 0)
    )
    err = jnp.sqrt(jnp.sum((last.plant.r - cases.sp) ** 2, axis=0))  # (3, B): batch last
    speed = jnp.sqrt(jnp.sum(last.plant.v**2, axis=0))
    nan = jnp.asarray(jnp.nan, met.end_err.dtype)
    return Summary(
        reached_sp=reached,
        clean=reached & ~violated & ~last.timeout,
        final_position_error_m=met.end_err,
        final_speed_m_s=met.end_speed,
        recovery_time_s=jnp.where(reached, met.t_in - cases.t_fail, nan),
        strategy_time_s=last.t_hold - cases.t_fail,
        connecting_path_s=last.t_line - t_detect,
        hold_position_error_m=err,
        hold_speed_m_s=speed,
        min_live_tension_N=met.min_tau,
        max_live_tension_N=met.max_tau,
        max_torque_demand_Nm=met.demand,
        torque_excess_Nm=met.excess,
        limits_violated=violated,
        tension_clipped_steps=met.clipped,
        tension_shortfall_N=met.shortfall,
        torque_saturated_steps=met.saturated,
        plant_tension_violations=met.violations,
        retightenings=met.retight,
        retightening_peak_N=jnp.where(met.retight > 0, met.retight_peak, nan),
        connect_failed_steps=met.connect_failed,
        connect_timeout=last.timeout,
        line_infeasible_steps=met.infeasible,
        planner_clipped_steps=met.planner_clipped,
        replan_exhausted=last.exhausted,
        lcp_residual=met.lcp_res,
        scenario=last.line.scenario,
        replans=last.line.replans,
        tracking_cost=met.j_track,
        torque_excess_cost=met.j_torque,
        shortfall_cost=met.j_short,
        slack_cost=met.j_slack,
    )


@partial(jax.jit, static_argnames=("record", "block"))
def rollout(
    robot: CableRobot,
    cases: FailureCase,
    settings: Settings = DEFAULT_SETTINGS,
    *,
    record: bool = False,
    block: int | None = None,
):
    r"""Roll out the recovery for a batch of failure cases (leading axis ``B`` on every leaf of
    ``cases``; the robot and the settings are shared).

    Returns ``(trajectory, summary)``: the :class:`~jaxcable.recovery.types.Summary` with
    leading axis ``B``, and (``record=True``) the
    :class:`~jaxcable.recovery.types.Trajectory` with axes ``(B, steps, ...)``, else None.
    ``block``: the block size of the event-driven parts (:func:`jaxcable.batching.masked_map`;
    default from the batch size). Jitted; ``jax.grad`` / ``jax.jacfwd`` go through it.
    """
    cases = _as_batch(robot, cases)
    batch = cases.broken.shape[0]
    block = default_block(batch) if block is None else int(block)
    # Inside, the batch axis is last (BATCH): move it there once, and back at the end.
    # (A NamedTuple, not a FailureCase: its check of the point axis would see the batch axis.)
    cases = _BatchLast(*(jnp.moveaxis(getattr(cases, f), 0, -1) for f in _BatchLast._fields))
    carry0, l0 = jax.vmap(lambda c: _init(robot, c, settings), in_axes=BATCH, out_axes=BATCH)(cases)

    def body(carry, k):
        return _step(robot, settings, block, cases, l0, carry, k, record)

    last, traj = jax.lax.scan(body, carry0, jnp.arange(settings.steps))
    summary = _summary(robot, cases, settings, last)
    if record:  # (steps, ..., B) -> (B, steps, ...)
        traj = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), traj)
    return traj, summary


def _as_batch(robot, cases: FailureCase) -> FailureCase:
    dtype = robot.anchors.dtype
    return FailureCase(
        r_fail=jnp.asarray(cases.r_fail, dtype),
        v_fail=jnp.asarray(cases.v_fail, dtype),
        t_fail=jnp.asarray(cases.t_fail, dtype),
        sp=jnp.asarray(cases.sp, dtype),
        broken=jnp.asarray(cases.broken, jnp.int32),
    )


@jax.jit
def simulate(robot: CableRobot, case: FailureCase, settings: Settings = DEFAULT_SETTINGS):
    r"""Roll out the recovery of one ``case`` (see the module docstring).

    Returns ``(Trajectory, Summary)`` (time series at the control rate; scalars). The same code
    as :func:`rollout` on a batch of one. Jitted (``settings``' static fields fix the shapes and
    are part of the compilation key); ``jax.grad`` through any float goes through it, and so
    does ``jax.vmap`` over cases (but :func:`simulate_batch` is the fast way to run many)."""
    batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], case)
    traj, summary = rollout(robot, batch, settings, record=True, block=1)
    return jax.tree_util.tree_map(lambda x: x[0], (traj, summary))


def simulate_batch(
    robot: CableRobot, cases: FailureCase, settings: Settings = DEFAULT_SETTINGS, *, devices=None
) -> Summary:
    r"""The summaries of a batch of failure cases (leading axis ``B``), without time series:
    :func:`rollout` sharded over ``devices`` (default: all local devices; each device rolls out
    its own slice of the batch, with no communication). Returns a
    :class:`~jaxcable.recovery.types.Summary` with leading axis ``B``."""
    from jaxcable.parallel import batch_mesh, pad_to

    devs = jax.local_devices() if devices is None else list(devices)
    cases = _as_batch(robot, cases)
    n = cases.broken.shape[0]
    if len(devs) < 2:
        return rollout(robot, cases, settings)[1]
    size = pad_to(n, len(devs))
    padded = jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)]) if size > n else x,
        cases,
    )
    out = _sharded(robot, padded, settings, batch_mesh(devs))
    return jax.tree_util.tree_map(lambda x: x[:n], out)


@partial(jax.jit, static_argnames=("mesh",))
def _sharded(robot, cases, settings, mesh):
    from jax.sharding import PartitionSpec as P

    def local(c):
        return rollout(robot, c, settings)[1]

    # Each device rolls out its own slice: nothing is communicated (check_vma off: the
    # event branches start from unbatched defaults).
    return jax.shard_map(
        local, mesh=mesh, in_specs=(P("batch"),), out_specs=P("batch"), check_vma=False
    )(cases)


class LineTrace(NamedTuple):
    r"""A planner-only rollout (Fig. 8): time ``t``, signed distance to the SP along the first
    line ``x`` (positive before the SP), speed towards the SP ``v``, commanded acceleration
    along the first line ``a``, the limits ``lo``, ``hi`` there, the planner ``mode``, and at the
    end the worst ``scenario`` met and the number of ``replans``."""

    t: jax.Array
    x: jax.Array
    v: jax.Array
    a: jax.Array
    lo: jax.Array
    hi: jax.Array
    mode: jax.Array
    scenario: jax.Array
    replans: jax.Array


@jax.jit
def line_rollout(robot, r0, v0, sp, broken, settings: Settings = DEFAULT_SETTINGS) -> LineTrace:
    r"""The straight-line planner alone with ideal tracking: the end effector moves exactly with
    the commanded acceleration along the line (no plant, no lateral error), at the control rate,
    for ``settings.duration``; after the line it holds with PD on the SP. This isolates the
    three scenarios of Fig. 4 / Fig. 8."""
    dt = 1.0 / settings.rate
    dtype = robot.anchors.dtype
    lim = _limits_fn(robot, jnp.asarray(broken), settings)
    line, _ = line_plan_checked(lim, r0, v0, sp, jnp.zeros((), dtype))
    d_first = line.d

    def step(carry, k):
        r, v, line, done = carry
        t = k * dt
        new, a_along, fin, lo, hi = line_step(
            line,
            r,
            v,
            t,
            sp,
            lim,
            resolution=settings.limits_resolution,
            kp=settings.kp_line,
            kd=settings.kd_line,
            max_replans=settings.max_replans,
        )
        new = jax.tree_util.tree_map(lambda a, b_: jnp.where(done, a, b_), line, new)
        acc_line = a_along * new.d
        acc_hold = settings.kp * (sp - r) - settings.kd * v
        acc = jnp.where(done, acc_hold, acc_line)
        done = done | fin
        v_new = v + dt * acc
        r_new = r + dt * v_new
        proj = jnp.dot(new.d, d_first)
        # Limits along the first line's direction (a reversed line swaps lower and upper).
        lo_1 = jnp.where(proj > 0, lo * proj, hi * proj)
        hi_1 = jnp.where(proj > 0, hi * proj, lo * proj)
        out = (
            t,
            jnp.dot(sp - r, d_first),
            jnp.dot(v, d_first),
            jnp.dot(acc, d_first),
            jnp.where(done, jnp.nan, lo_1),
            jnp.where(done, jnp.nan, hi_1),
            new.mode,
        )
        return (r_new, v_new, new, done), out

    (r, v, line, done), outs = jax.lax.scan(
        step, (r0, v0, line, jnp.asarray(False)), jnp.arange(settings.steps)
    )
    return LineTrace(*outs, scenario=line.scenario, replans=line.replans)
