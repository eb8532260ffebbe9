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
* **A second failure** (robots of 5 or more cables; ``FailureCase.broken2``, issue 17, not in
  the paper): cable ``broken2`` breaks at ``t_fail2`` (the plant at once, the controller
  ``detection_delay`` later, as the first). At its detection the strategy starts again,
  whatever its phase: a connecting path, a line to ``sp2``, a hold there. Every stage reads the
  broken set at the step's time (:func:`dead_cables`; the limits and the connecting path as a
  mask). Without ``broken2`` the program is the one-failure one.

Every phase yields a commanded acceleration ``a`` (eq. 24: the line's acceleration along ``d``
in the absolute frame); tensions from the distribution above, and motor torques from eq. 7 with
``l'' = -u . a' - u' . v``, where ``a' = (S tau)/m + g`` is the acceleration the tensions
actually give. Commands are clipped to their limits before they reach the plant (tensions to
``[tau_min, tau_max]``, torques to ``[c_min, c_max]``, or to the bounds at the motors' speeds
with the optional motor speed and power limits), and every clip after the failure is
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

from jaxcable.batching import computed_once, default_block, masked_map
from jaxcable.limits.api import planning_limits
from jaxcable.model.kinematics import direct_kinematics, unit_vectors
from jaxcable.model.robot import CableRobot, check_two_broken, motor_speed, torque_bounds
from jaxcable.model.vectors import (
    matvec,
    mdot,
    rany,
    rmax,
    rnanmax,
    rnanmin,
    rsum,
    safe_sqrt,
    solve3,
    vecmat,
    weighted_gram,
)
from jaxcable.recovery.connecting import Connect, connect_iterative, connect_lp, moving_frame
from jaxcable.recovery.metrics import (
    Summary,
    accumulate,
    init_accumulators,
    reset_latches,
    summary_from,
    unpack,
)
from jaxcable.recovery.planner import (
    LineState,
    LineStep,
    line_advance,
    line_plan,
    line_plan_checked,
    line_replan,
    line_step,
    search_limits,
)
from jaxcable.recovery.plant import (
    PlantState,
    plant_accelerations,
    plant_integrate,
    plant_tensions_exact,
    plant_tensions_warm,
    rest_state,
)
from jaxcable.recovery.redundant import connect_lp_general, distribute_exact
from jaxcable.recovery.types import (
    PLANNING,
    REACHED_POS,
    REACHED_SPEED,
    FailureCase,
    Phase,
    Settings,
    Trajectory,
)
from jaxcable.xla import current_keeper, jit_rollout, traced

__all__ = [
    "rollout",
    "simulate",
    "simulate_batch",
    "line_rollout",
    "LineTrace",
    "DEFAULT_SETTINGS",
    "RETIGHT_WINDOW_S",
    "StepContext",
    "Sensed",
    "Transition",
    "Command",
    "PlantOut",
    "Carry",
    "sense",
    "plan_events",
    "transition",
    "connecting_path",
    "command",
    "plant_substeps",
    "observe",
    "update_metrics",
    "finalize",
    "phase_bucket",
    "nominal_state",
]

#: The defaults of :class:`Settings` (the paper case's strategy and simulation).
DEFAULT_SETTINGS = Settings()
#: After a slack cable snaps taut again, the constraint stabilisation (``stab_omega``) catches
#: it with a tension peak (shared/PAPER-NOTES): the largest live tension in this window [s]
#: after a re-tightening is reported (``retightening_peak_N``). Since 0.3 the window exempts
#: nothing: a peak above ``tau_max`` is a plant tension violation like any other.
RETIGHT_WINDOW_S = 0.02
#: A commanded tension differing from its unclipped value by more than this [N] was clipped
#: (counted in ``tension_clipped_steps``; the size is the force shortfall).
_CLIP_EPS = 1e-6


class _BatchLast(NamedTuple):
    """The fields of a batch of :class:`FailureCase` with the batch axis last."""

    r_fail: jax.Array
    v_fail: jax.Array
    t_fail: jax.Array
    sp: jax.Array
    broken: jax.Array
    broken2: jax.Array | None = None
    t_fail2: jax.Array | None = None
    sp2: jax.Array | None = None


def dead_cables(case, m: int, t, delay=0.0) -> jax.Array:
    r"""``(m,)`` bool: the cables broken by time ``t - delay`` (one sample; ``delay``: the
    detection delay, for what the controller knows). With a second failure (``broken2 >= 0``)
    its cable joins at ``t_fail2``."""
    idx = jnp.arange(m)
    dead = (idx == case.broken) & (t >= case.t_fail + delay)
    if case.broken2 is not None:
        dead = dead | ((idx == case.broken2) & (t >= case.t_fail2 + delay))
    return dead


def _second_seen(case, t, delay) -> jax.Array:
    """Whether a second failure has been detected by ``t`` (False without one)."""
    if case.broken2 is None:
        return jnp.zeros((), bool)
    return (case.broken2 >= 0) & (t >= case.t_fail2 + delay)


def safe_pose_at(case, t, delay) -> jax.Array:
    r"""The safe pose the strategy aims at at ``t``: ``sp``, then ``sp2`` from the detection
    of a second failure on."""
    if case.sp2 is None:
        return case.sp
    return jnp.where(_second_seen(case, t, delay), case.sp2, case.sp)


def _broken_arg(case, m: int, t, delay):
    r"""The broken set as the limits and the connecting path take it: the index with one
    failure (the one-failure program), else the mask of the failures detected by ``t``."""
    if case.broken2 is None:
        return case.broken
    return dead_cables(case, m, t, delay) | (jnp.arange(m) == case.broken)


class StepContext(NamedTuple):
    r"""What every stage of a control step reads: the robot and settings (shared by the
    batch), ``t`` the time at the start of the step [s], ``dt`` the control period [s] and
    ``block`` the block size of the event-driven passes (static)."""

    robot: CableRobot
    settings: Settings
    t: jax.Array
    dt: float
    block: int


class Carry(NamedTuple):
    r"""The rollout's state between control steps (one sample; batch axis last in a batch)."""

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
    acc: dict  # the metric accumulators (jaxcable.recovery.metrics)
    seen2: jax.Array  # a second failure has been detected (the strategy restarted)


class Sensed(NamedTuple):
    r"""Stage :func:`sense`: the estimates and the transitions that need no plan."""

    r_est: jax.Array
    v_est: jax.Array
    phase: jax.Array
    v_perp: jax.Array
    end_connect: jax.Array
    timeout: jax.Array
    restart: jax.Array  # a second failure was detected in this step (the strategy restarts)
    sp: jax.Array  # the safe pose aimed at from this step (sp2 after a second failure)


class Transition(NamedTuple):
    r"""Stage :func:`transition`: the phases and the line after this step's events."""

    phase: jax.Array  # after this step: the phase whose command the step applies
    line: LineState
    t_line: jax.Array
    t_hold: jax.Array
    hold_target: jax.Array
    exhausted: jax.Array  # the replan budget ran out at this step
    to_hold: jax.Array  # the strategy ends at this step
    in_line: jax.Array  # the line's state is live (its limits are recorded)
    restart: jax.Array  # a second failure was detected at this step: the strategy restarted


class Command(NamedTuple):
    r"""Stage :func:`command`: the commanded acceleration ``a``, the applied torques ``c``
    (clipped), the plant's live set ``alive_p``, and what the clips cost."""

    a: jax.Array
    c: jax.Array
    alive_p: jax.Array
    clipped: jax.Array  # commanded tensions clipped to their bounds
    shortfall: jax.Array  # the force the clipped tensions miss [N]
    short_sq: jax.Array  # its square [N^2] (smooth)
    demand: jax.Array  # (m,) unclipped torques [N m]
    beyond: jax.Array  # (m,) demand beyond [c_min, c_max] (negative inside) [N m]
    # (m,) demand beyond the speed-dependent bounds at the estimated motor speeds (negative
    # inside; equal to ``beyond`` when the motor speed and power limits are off) [N m]
    beyond_speed: jax.Array
    live_motor: jax.Array  # (m,) bool: a live, coupled motor the controller drives


class PlantOut(NamedTuple):
    r"""Stage :func:`plant_substeps`: the state at the end of the step, the taut set, and per
    substep the tensions ``taus`` and taut sets ``tauts`` (substeps, m); ``retight``: a live
    cable snapped taut again; ``lcp_res``: the step's largest LCP residual."""

    state: PlantState
    taut: jax.Array
    taus: jax.Array
    tauts: jax.Array
    retight: jax.Array
    lcp_res: jax.Array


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
    return tau, clipped, safe_sqrt(sq), sq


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


def _variant_flag(settings, fn):
    r"""``fn(variant's fields)`` for the planning variant: a Python bool for a static variant or
    where every variant of the study agrees, else the traced boolean of ``settings.variant``
    (the variant as data: shared by the batch)."""
    if settings.variant is None:
        return bool(fn(dict(actuator=settings.actuator, limits_method=settings.limits_method)))
    table = [bool(fn(PLANNING[p])) for p in settings.variants]
    if len(set(table)) == 1:
        return table[0]
    return jnp.asarray(table)[settings.variant]


def _limits_fn(robot, broken, settings):
    r"""``(r, d, v) -> (a_min, a_max)`` of the planning variant: one copy of the kernel for
    every variant, the variant's actuator rows and method as data
    (:func:`jaxcable.limits.api.planning_limits`; a ``lax.switch`` over the variants held three
    copies at each of the planner's call sites)."""
    actuator = _variant_flag(settings, lambda f: f["actuator"])
    iterative = _variant_flag(settings, lambda f: f["limits_method"] == "iterative")

    def lim(r, d, v):
        out = planning_limits(robot, r, d, v, broken, actuator=actuator, iterative=iterative)
        return out.a_min, out.a_max

    return lim


def _connect_fn(robot, settings):
    m = robot.n_cables

    def with_(connect, actuator):
        if connect == "lp" and m > 4:  # more than three live cables: the general LP (exact)

            def general(r, v, sp, broken):
                mask = broken if broken.ndim else jnp.arange(m) == broken
                return connect_lp_general(robot, r, v, sp, mask, actuator=actuator)

            return general
        if connect == "lp":
            return partial(connect_lp, robot, actuator=actuator)
        return partial(connect_iterative, robot, angles=settings.angles, actuator=actuator)

    if settings.variant is None:
        return with_(settings.connect, settings.actuator)
    # The planning variant as data: the batch shares one index, so only its branch runs. One
    # branch per connecting method, the actuator rows as data in it (the general LP of more
    # than three live cables takes them static: one branch per variant there).
    names = settings.variants
    actuator = _variant_flag(settings, lambda f: f["actuator"])
    data = not isinstance(actuator, bool) and m <= 4
    keys = [(PLANNING[p]["connect"], None if data else PLANNING[p]["actuator"]) for p in names]
    unique = list(dict.fromkeys(keys))  # ordered
    branches = [with_(c, actuator if act is None else act) for c, act in unique]
    if len(branches) == 1:
        return branches[0]
    index = jnp.asarray([unique.index(key) for key in keys], jnp.int32)[settings.variant]
    return lambda *a: jax.lax.switch(index, branches, *a)


def nominal_state(robot: CableRobot, case: FailureCase, l0, t) -> PlantState:
    r"""The nominal motion before the failure, prescribed (one sample): ``r(t) = r_fail +
    v_fail (t - t_fail)`` at constant velocity, the motors' angles and speeds those of the
    taut cables (eqs. 6, 12). Prescribed, not simulated (changed in 0.3), so that the state
    at the failure is the stored ``(r_fail, v_fail)`` exactly, wherever the line before it
    passes."""
    r = case.r_fail + case.v_fail * (t - case.t_fail)
    return rest_state(robot, r, case.v_fail, l0)[0]


def _init(robot, case: FailureCase, settings: Settings):
    """The carry at t = 0 and the calibration lengths for one case."""
    m = robot.n_cables
    dtype = robot.anchors.dtype
    r_start = case.r_fail - case.v_fail * case.t_fail
    plant0, l0 = rest_state(robot, r_start, case.v_fail)
    nan = jnp.asarray(jnp.nan, dtype)
    zero = jnp.zeros((), dtype)
    line0 = line_plan(r_start, case.v_fail, case.sp, zero, jnp.ones((), dtype))
    carry = Carry(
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
        acc=init_accumulators(dtype),
        seen2=jnp.zeros((), bool),
    )
    return carry, l0


def sense(ctx: StepContext, case, l0, carry: Carry) -> Sensed:
    """Stage 1 (one sample): sensing (section 4.1) and the transitions that need no plan."""
    robot, settings, t = ctx.robot, ctx.settings, ctx.t
    m = robot.n_cables
    dtype = robot.anchors.dtype
    delay = settings.detection_delay
    detected = t >= case.t_fail + delay
    alive_c = (~dead_cables(case, m, t, delay)).astype(dtype)
    st = carry.plant
    lengths = l0 + robot.rho * st.theta
    r_est = direct_kinematics(
        robot.anchors, lengths, alive_c, gravity=robot.gravity, r0=carry.r_est, iterations=3
    )
    v_est = _velocity(robot, r_est, st.omega, alive_c)
    phase = jnp.where((carry.phase == Phase.NOMINAL) & detected, Phase.CONNECTING, carry.phase)
    # A second failure detected in this step: the strategy starts again from the new live set
    # (a connecting path, then a line to ``sp2``), whatever phase it was in.
    # (A flag in the carry, not a comparison with t - dt: that can differ by an ulp from the
    # previous step's time, and the restart must fire exactly once.)
    seen2 = _second_seen(case, t, delay)
    restart = seen2 & ~carry.seen2
    phase = jnp.where(restart, Phase.CONNECTING, phase)
    sp = safe_pose_at(case, t, delay)
    _, _, _, v_perp = moving_frame(r_est, v_est, sp)
    t_detect = case.t_fail if case.t_fail2 is None else jnp.where(seen2, case.t_fail2, case.t_fail)
    since = t - (t_detect + delay)
    connecting = phase == Phase.CONNECTING
    reached = connecting & (v_perp < settings.connect_threshold)
    timeout = connecting & ~reached & (since >= settings.max_connect_s)
    return Sensed(r_est, v_est, phase, v_perp, reached | timeout, timeout, restart, sp)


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


#: Samples per block of the planning pass of :func:`plan_events` (at most the rollout's
#: ``block``). Its candidate search is a ``lax.while_loop``, which under ``jax.vmap`` runs
#: until every sample of the block has its law: in a block of 8, one sample whose search finds
#: no admissible law (all 5 iterations) held the others, most of which stop after 1 or 2, and
#: most blocks held 2-3 events and 5-6 copies. Blocks of 2: 0.87x and 0.95x the rollout's time
#: of blocks of 8 and of 4 (``benchmarks/rollout_rate.py``, 10-12 paired rounds each); blocks
#: of 1 ran as fast as blocks of 2 (0.99x).
PLAN_BLOCK = 2


def _vm(f):
    """``f`` (one sample) over the batch axis of every argument and result."""
    return jax.vmap(f, in_axes=BATCH, out_axes=BATCH)


def plan_events(ctx: StepContext, cases, carry: Carry, sensed: Sensed) -> LineStep:
    r"""Stage 2 (the batch, batch axis last): the line's step for every sample (one limit
    evaluation each; with more than 4 live cables, for the samples on the line only), and planning
    only for the samples whose event fired
    (:func:`jaxcable.batching.masked_map`): the connecting path ended (plan from the measured
    velocity, then advance the new line) or the end effector stopped off the SP (plan from
    rest at the stop). At most one plan per sample and step, in one masked pass: the search's
    starting limits (2 limit evaluations, also the new line's first step's), then the
    candidate laws in order until one is admissible (16 evaluations each, 8 laws at a time:
    128 where one of the two shortest durations has an admissible law, up to 640;
    :func:`line_plan_checked`)."""
    robot, settings, t, block = ctx.robot, ctx.settings, ctx.t, ctx.block
    kwargs = _line_kwargs(settings)
    m, delay = robot.n_cables, settings.detection_delay

    def limits_of(case):
        return _limits_fn(robot, _broken_arg(case, m, t, delay), settings)

    def advance_with(limits_of):
        def advance(case, line, s: Sensed):
            step = line_advance(line, s.r_est, s.v_est, t, s.sp, limits_of(case), **kwargs)
            need = s.end_connect | ((s.phase == Phase.LINE) & step.replan)
            return step, need

        return advance

    def no_limits(case):  # off the line: the step's result is never used (``transition``)
        nan = jnp.full((), jnp.nan, robot.anchors.dtype)
        return lambda r, d, v: (nan, nan)

    with_limits = advance_with(limits_of)
    args = (cases, carry.line, sensed)
    if robot.n_cables <= 5:
        # Three or four live cables: the limits are the closed forms of ``limits_three`` and
        # ``limits_four``, cheaper for every sample than the gather and scatter of a masked
        # pass (and than its compile time).
        adv, need = _vm(with_limits)(*args)
    else:
        # The limits (the zonotope method) only for the samples on the line (nominal,
        # connecting and hold samples take the line's step without them, and nothing reads
        # it): one limit evaluation per sample on the line and step, none elsewhere.
        on_line = sensed.phase == Phase.LINE
        idle = _vm(advance_with(no_limits))(*args)
        adv, need = masked_map(
            with_limits, on_line, args, idle, min(8 * block, on_line.shape[0]), axis=BATCH
        )

    def v_plan(s: Sensed):
        return jnp.where(s.end_connect, s.v_est, 0.0 * s.v_est)

    def event(case, s: Sensed, adv_: LineStep):
        # One plan: the search's starting limits once (the search and the new line's first
        # step share them), the candidates in order until one is admissible.
        fn, v = limits_of(case), v_plan(s)
        lim = search_limits(fn, s.r_est, v, s.sp)
        plan, _ = line_plan_checked(fn, s.r_est, v, s.sp, t, limits=lim)
        # The connecting path ended: the new line's first step, at its start (v = v_est).
        started = line_advance(
            plan, s.r_est, s.v_est, t, s.sp, fn, limits=(lim.lo0, lim.hi0), **kwargs
        )
        back = line_replan(adv_, plan, t)  # stopped off the SP: the way back from rest
        return jax.tree_util.tree_map(lambda a, b: jnp.where(s.end_connect, a, b), started, back)

    return masked_map(event, need, (cases, sensed, adv), adv, min(PLAN_BLOCK, block), axis=BATCH)


def transition(ctx: StepContext, carry: Carry, s: Sensed, lo: LineStep) -> Transition:
    r"""Stage 3 (one sample): the phase after this step's events. The connecting path hands
    over to the line when it ends; the line hands over to the hold when its law is over or it
    stopped off the SP with no law left (``exhausted``: the hold then keeps the stop point).
    A second failure (``s.restart``) starts the strategy again: the end of the connecting
    path, the hold's start and target are those of the new run."""
    t = ctx.t
    phase = jnp.where(s.end_connect, Phase.LINE, s.phase)
    in_line = phase == Phase.LINE
    exhausted = in_line & lo.exhausted
    to_hold = in_line & (lo.done | lo.exhausted)
    nan = jnp.full_like(carry.t_line, jnp.nan)
    t_line, t_hold = (jnp.where(s.restart, nan, x) for x in (carry.t_line, carry.t_hold))
    hold_target = jnp.where(s.restart, s.sp, carry.hold_target)
    return Transition(
        phase=jnp.where(to_hold, Phase.HOLD, phase),
        line=jax.tree_util.tree_map(lambda a, b: jnp.where(in_line, a, b), lo.state, carry.line),
        t_line=jnp.where(s.end_connect, t, t_line),
        t_hold=jnp.where(to_hold & jnp.isnan(t_hold), t, t_hold),
        hold_target=jnp.where(exhausted, s.r_est, hold_target),
        exhausted=exhausted,
        to_hold=to_hold,
        in_line=in_line,
        restart=s.restart,
    )


def connecting_path(ctx: StepContext, cases, sensed: Sensed, tr: Transition) -> Connect:
    r"""Stage 4 (the batch): the connecting path (the LP of eq. 18 or the iterative method)
    for the samples in it after this step's transitions; a zero force elsewhere."""
    robot, settings = ctx.robot, ctx.settings
    dtype = robot.anchors.dtype
    connecting = tr.phase == Phase.CONNECTING
    connect = _connect_fn(robot, settings)
    batch = connecting.shape[0]
    default = Connect(
        force=jnp.zeros((3, batch), dtype),
        tau=jnp.zeros((robot.n_cables, batch), dtype),
        ok=jnp.ones((batch,), bool),
        angle=jnp.zeros((batch,), dtype),
        fallback=jnp.zeros((batch,), bool),
    )
    # Many samples connect at once (failures at one time): larger blocks for this pass.
    m, delay, t = robot.n_cables, settings.detection_delay, ctx.t
    return masked_map(
        lambda c, s: connect(s.r_est, s.v_est, s.sp, _broken_arg(c, m, t, delay)),
        connecting,
        (cases, sensed),
        default,
        min(8 * ctx.block, batch),
        axis=BATCH,
    )


def command(ctx: StepContext, case, s: Sensed, tr: Transition, a_along, cn: Connect) -> Command:
    r"""Stage 5 (one sample): the phase's commanded acceleration (eq. 24 on the line), the
    tensions closest to the middle of their bounds that give it (clipped to the bounds), and
    the motor torques of eq. 7 for the acceleration the clipped tensions give (clipped to
    the torque bounds at the estimated motor speeds ``-(u . v)/rho``,
    :func:`~jaxcable.model.robot.torque_bounds`: ``[c_min, c_max]`` when the motor speed and
    power limits are off). Every clip is returned with its size: ``beyond`` against the static
    bounds, ``beyond_speed`` against the speed-dependent ones."""
    robot, settings, t = ctx.robot, ctx.settings, ctx.t
    m = robot.n_cables
    dtype = robot.anchors.dtype
    alive_p = (~dead_cables(case, m, t)).astype(dtype)
    alive_c = (~dead_cables(case, m, t, settings.detection_delay)).astype(dtype)
    r_est, v_est, ln = s.r_est, s.v_est, tr.line
    r_ref = case.r_fail + case.v_fail * (t - case.t_fail)
    a_nom = settings.kp * (r_ref - r_est) + settings.kd * (case.v_fail - v_est)
    off = r_est - ln.origin - mdot(r_est - ln.origin, ln.d) * ln.d
    v_off = v_est - mdot(v_est, ln.d) * ln.d
    a_line = a_along * ln.d - settings.kp_line * off - settings.kd_line * v_off
    a_hold = settings.kp * (tr.hold_target - r_est) - settings.kd * v_est
    ph = tr.phase
    a = jnp.select(
        [ph == Phase.NOMINAL, ph == Phase.CONNECTING, ph == Phase.LINE],
        [a_nom, cn.force / robot.mass, a_line],
        a_hold,
    )
    if m > 4:
        # More than three live cables (issue 17): the tensions closest to the middle of the
        # bounds that give the force exactly (jaxcable.recovery.redundant); where none exists,
        # the clipped minimum-norm ones, as with three (counted as clipped, sized as shortfall).
        dist = distribute_exact(robot, r_est, a, alive_c, fallback=False)
        tau_cmd, shortfall = dist.tau, dist.shortfall
        short_sq, dist_clipped = shortfall * shortfall, ~dist.feasible
    else:
        tau_raw, tau_cmd, shortfall, short_sq = _distribute(robot, r_est, a, alive_c)
        dist_clipped = rany(jnp.abs(tau_raw - tau_cmd) > _CLIP_EPS)
    use_conn = (ph == Phase.CONNECTING) & cn.ok
    tau_cmd = jnp.where(use_conn, cn.tau, tau_cmd)
    clipped = ~use_conn & dist_clipped
    shortfall = jnp.where(use_conn, 0.0, shortfall)
    short_sq = jnp.where(use_conn, 0.0, short_sq)
    # The acceleration the (clipped) tensions give: the torques of eq. 7 are computed for it,
    # so that the plant's tensions follow the commanded ones instead of fighting them.
    u_est, _ = unit_vectors(robot.anchors, r_est)
    a_ach = vecmat(alive_c * tau_cmd, u_est) / robot.mass + robot.gravity
    demand = _torques(robot, r_est, v_est, a_ach, tau_cmd)
    live_motor = alive_c * alive_p > 0
    beyond = jnp.maximum(robot.c_min - demand, demand - robot.c_max)
    c_lo, c_hi = torque_bounds(robot, motor_speed(robot.rho, matvec(u_est, v_est)))
    beyond_speed = jnp.maximum(c_lo - demand, demand - c_hi)
    c = jnp.clip(demand, c_lo, c_hi) * alive_c * alive_p
    return Command(
        a, c, alive_p, clipped, shortfall, short_sq, demand, beyond, beyond_speed, live_motor
    )


def plant_substeps(ctx: StepContext, cases, l0, carry: Carry, cmd: Command) -> PlantOut:
    r"""Stage 6 (the batch): ``substeps`` plant steps with the torques held
    (:mod:`jaxcable.recovery.plant`): the warm-started LCP for everyone, the exact enumeration
    only where the taut set changed. Before the failure the state at the end of the step is
    the prescribed nominal motion (:func:`nominal_state`)."""
    robot, settings, t, block = ctx.robot, ctx.settings, ctx.t, ctx.block
    m = robot.n_cables
    h = ctx.dt / settings.substeps
    stab = settings.stab_omega

    def warm(st, c_, l_, alive, taut_prev):
        return plant_tensions_warm(robot, st, c_, l_, alive, stab, taut_prev)

    def exact(st, c_, l_, alive):
        return plant_tensions_exact(robot, st, c_, l_, alive, stab)

    def advance(case, st, c_, tau, taut, taut_prev, res, res_max, retight):
        rdd, thdd = plant_accelerations(robot, st, c_, tau)
        st = plant_integrate(st, rdd, thdd, h)
        live = (t >= case.t_fail) & ~dead_cables(case, m, t)
        retight = retight | rany(live & (taut > 0) & (taut_prev == 0))
        return st, jnp.maximum(res_max, res), retight

    def sub(sc, _):
        st, taut_prev, res_max, retight = sc
        tau, taut, ok, res = _vm(warm)(st, cmd.c, l0, cmd.alive_p, taut_prev)
        tau, taut, res = masked_map(
            exact, ~ok, (st, cmd.c, l0, cmd.alive_p), (tau, taut, res), block, axis=BATCH
        )
        st, res_max, retight = _vm(advance)(
            cases, st, cmd.c, tau, taut, taut_prev, res, res_max, retight
        )
        return (st, taut, res_max, retight), (tau, taut)

    batch = cmd.c.shape[-1]
    zero = jnp.zeros((batch,), carry.plant.r.dtype)
    init = (carry.plant, carry.taut, zero, jnp.zeros((batch,), bool))
    (st, taut, lcp_res, retight), (taus, tauts) = jax.lax.scan(
        sub, init, None, length=settings.substeps
    )
    before = ~(t >= cases.t_fail)

    def prescribe(st_taut):
        st, taut = st_taut
        nominal = _prescribed(ctx, cases, l0)
        keep = jax.tree_util.tree_map(lambda a, b: jnp.where(before, a, b), nominal, st)
        # The prescribed motion's taut set is the start's: every cable (the warm start of the
        # first substep after the failure does not depend on the simulated nominal step, so
        # that :func:`_nominal_step` gives the same carry without simulating it).
        return keep, jnp.where(before, jnp.ones_like(taut), taut)

    # A branch of the whole batch, not a select per sample: once every sample has failed (most
    # of a run) the nominal motion costs nothing.
    st, taut = jax.lax.cond(jnp.any(before), prescribe, lambda s: s, (st, taut))
    return PlantOut(st, taut, taus, tauts, retight, lcp_res)


def _prescribed(ctx: StepContext, cases, l0) -> PlantState:
    """The batch's prescribed nominal state at the end of the step (:func:`nominal_state`)."""
    return _vm(lambda c, l_: nominal_state(ctx.robot, c, l_, ctx.t + ctx.dt))(cases, l0)


def _steps_since(since, retight) -> jax.Array:
    """Control steps since the last re-tightening after this step (saturating)."""
    return jnp.where(retight, 0, jnp.minimum(since + 1, 1 << 20))


def phase_bucket(phase) -> jax.Array:
    r"""The judged phase of a step after the failure (index into
    :data:`jaxcable.recovery.metrics.PHASE_NAMES`) from the phase whose command it applies:
    NOMINAL (the detection delay) and CONNECTING -> 0 (connecting path), LINE -> 1, HOLD -> 2."""
    return jnp.clip(jnp.asarray(phase) - Phase.CONNECTING, 0, 2)


def observe(
    ctx: StepContext,
    case,
    tr: Transition,
    lo: LineStep,
    cn: Connect,
    cmd: Command,
    pl: PlantOut,
    in_window,
) -> dict:
    r"""Stage 7a (one sample): this step's value of every accumulated row of the metrics table
    (:data:`jaxcable.recovery.metrics.METRICS`). One tolerance policy: a limit is violated
    beyond ``limit_tol`` times its range (torques: ``c_max - c_min``; tensions and force
    shortfalls: ``tau_max - tau_min``)."""
    robot, settings, dt = ctx.robot, ctx.settings, ctx.dt
    m = robot.n_cables
    c_rng, t_rng = robot.c_max - robot.c_min, robot.tau_max - robot.tau_min  # (m,)
    tol_c = settings.limit_tol * c_rng  # (m,) [N m]
    tol_t = settings.limit_tol * t_rng  # (m,) [N]
    live = ~dead_cables(case, m, ctx.t)[None, :]  # (1, m): judged after the first failure
    taus = pl.taus  # (substeps, m)
    tau_live = jnp.where(live, taus, jnp.nan)
    outside = (taus < (robot.tau_min - tol_t)[None, :]) | (taus > (robot.tau_max + tol_t)[None, :])
    slack = live & (pl.tauts == 0)
    motor = cmd.live_motor
    excess = jnp.where(motor, jnp.maximum(cmd.beyond, 0.0), 0.0)
    st = pl.state
    sp = safe_pose_at(case, ctx.t, settings.detection_delay)
    err2 = mdot(st.r - sp, st.r - sp)
    err, speed = jnp.sqrt(err2), jnp.sqrt(mdot(st.v, st.v))
    in_connect = tr.phase == Phase.CONNECTING
    on_line = tr.phase == Phase.LINE
    below = jnp.maximum(robot.tau_min[None, :] - taus, 0.0)
    return {
        "final_position_error_m": (err, tr.to_hold),
        "final_speed_m_s": (speed, tr.to_hold),
        "recovery_time_s": (ctx.t + dt, (err < REACHED_POS) & (speed < REACHED_SPEED)),
        "torque_saturated_steps": rany(motor & (cmd.beyond > tol_c)),
        "speed_saturated_steps": rany(motor & (cmd.beyond_speed > tol_c)),
        "torque_excess_Nm": rmax(excess),
        "max_torque_demand_Nm": rmax(jnp.where(motor, jnp.abs(cmd.demand), 0.0)),
        "tension_clipped_steps": cmd.clipped,
        "tension_shortfall_N": cmd.shortfall,
        "tension_shortfall_steps": cmd.shortfall > rmax(tol_t),
        "plant_tension_violations": rany(rany(live & outside)),
        "slack_steps": rany(rany(slack)),
        "retightenings": pl.retight,
        "retightening_peak_N": jnp.where(in_window, rnanmax(rnanmax(tau_live)), -jnp.inf),
        "min_live_tension_N": rnanmin(rnanmin(tau_live)),
        "max_live_tension_N": rnanmax(rnanmax(tau_live)),
        # Every violation criterion above as one signed excess over its tolerance (a share
        # of the limit's range): > 0 exactly where one of them is met.
        "limit_excess": jnp.maximum(
            jnp.maximum(
                # Divided inside the where: -inf / c_rng would give a NaN derivative w.r.t.
                # the torque limits (inf * 0 in the JVPs of the division and of the max).
                rmax(
                    jnp.where(
                        motor,
                        (jnp.maximum(cmd.beyond, cmd.beyond_speed) - tol_c) / c_rng,
                        -jnp.inf,
                    )
                ),
                (cmd.shortfall - rmax(tol_t)) / rmax(t_rng),
            ),
            rmax(
                rmax(
                    jnp.where(
                        live,
                        jnp.maximum(
                            (robot.tau_min - tol_t)[None, :] - taus,
                            taus - (robot.tau_max + tol_t)[None, :],
                        )
                        / t_rng[None, :],
                        -jnp.inf,
                    )
                )
            ),
        ),
        "connect_failed_steps": in_connect & ~cn.ok,
        "connect_fallback_steps": in_connect & cn.ok & cn.fallback,
        "line_infeasible_steps": on_line & ~jnp.isfinite(lo.lo),
        "planner_clipped_steps": on_line & lo.clipped,
        "lcp_residual": pl.lcp_res,
        # Smooth costs: plain sums of squares (no max, no count), so that their derivatives
        # are those of the path.
        "tracking_cost": dt * err2,
        "torque_excess_cost": dt * rsum(excess * excess),
        "shortfall_cost": dt * cmd.short_sq,
        # Unrolled sums (rsum): a jnp.sum over (substeps, m) became a reduction kernel that
        # XLA:CPU ran multi-threaded at every step, ~30 % of a rollout's time (0.3.0).
        "slack_cost": dt * rsum(rsum(jnp.where(live, below * below, 0.0))) / taus.shape[0],
    }


def update_metrics(ctx: StepContext, case, carry: Carry, tr: Transition, lo, cn, cmd, pl):
    r"""Stage 7 (one sample): the metric update, ``(accumulators, steps since the last
    re-tightening)``: :func:`observe`, then :func:`jaxcable.recovery.metrics.accumulate` by
    the table, the step attributed to the phase whose command it applied
    (:func:`phase_bucket`), judged only after the failure."""
    since = _steps_since(carry.since_retight, pl.retight)
    in_window = since * ctx.dt < RETIGHT_WINDOW_S
    obs = observe(ctx, case, tr, lo, cn, cmd, pl, in_window)
    acc = carry.acc
    if case.broken2 is not None:  # a restarted strategy is judged where its new run ends
        acc = reset_latches(acc, tr.restart)
    acc = accumulate(acc, obs, phase_bucket(tr.phase), ctx.t >= case.t_fail)
    return acc, since


def finalize(case, settings: Settings, last: Carry) -> Summary:
    r"""The :class:`Summary` of one sample from its last carry: the accumulated rows, and the
    rows the table marks ``final`` (the verdict)."""
    acc = unpack(last.acc)
    delay = settings.detection_delay
    # A second failure within the run restarted the strategy: it is judged from its detection.
    seen2 = last.seen2
    t_detect = (
        case.t_fail if case.t_fail2 is None else jnp.where(seen2, case.t_fail2, case.t_fail)
    ) + delay
    sp = case.sp if case.sp2 is None else jnp.where(seen2, case.sp2, case.sp)
    nan = jnp.asarray(jnp.nan, acc["final_position_error_m"].dtype)
    unfinished = last.phase != Phase.HOLD
    reached = (
        (acc["final_position_error_m"] < REACHED_POS)
        & (acc["final_speed_m_s"] < REACHED_SPEED)
        & ~last.exhausted
        & ~unfinished
    )

    def phase_violated(i):
        return (
            (acc["torque_saturated_steps"][i] > 0)
            | (acc["speed_saturated_steps"][i] > 0)
            | (acc["tension_shortfall_steps"][i] > 0)
            | (acc["plant_tension_violations"][i] > 0)
        )

    in_connect = phase_violated(0) | (acc["connect_failed_steps"] > 0)
    in_line = phase_violated(1) | (acc["line_infeasible_steps"] > 0)
    violated = in_connect | in_line
    first = jnp.where(in_connect, 1, jnp.where(in_line, 2, 0)).astype(jnp.int32)
    final = {
        "reached_sp": reached,
        "clean": reached & ~violated & ~last.timeout,
        "limits_violated": violated,
        "first_violation_phase": first,
        "strategy_unfinished": unfinished,
        "connect_timeout": last.timeout,
        "replan_exhausted": last.exhausted,
        "recovery_time_s": jnp.where(reached, acc["recovery_time_s"] - case.t_fail, nan),
        "strategy_time_s": last.t_hold - case.t_fail,
        "connecting_path_s": last.t_line - t_detect,
        "hold_position_error_m": jnp.sqrt(mdot(last.plant.r - sp, last.plant.r - sp)),
        "hold_speed_m_s": jnp.sqrt(mdot(last.plant.v, last.plant.v)),
        "scenario": last.line.scenario,
        "replans": last.line.replans,
    }
    return summary_from(acc, final)


def _context(robot, settings, block, k) -> StepContext:
    """The context of control step ``k`` (its time ``k dt``)."""
    dt = 1.0 / settings.rate
    return StepContext(robot, settings, k * dt, dt, block)


def _sense(ctx: StepContext, cases, l0, carry: Carry) -> Sensed:
    """Stage :func:`sense` for the whole batch (batch axis last)."""
    # Each stage under its own name scope: profiles and HLO dumps name the stage of every op.
    with jax.named_scope("sense"):
        return _vm(lambda c, l_, cr: sense(ctx, c, l_, cr))(cases, l0, carry)


def _step(ctx: StepContext, cases, l0, carry: Carry, record: bool, sensed: Sensed | None = None):
    r"""One control step of the whole batch (batch axis last everywhere): the stages in order
    (``sensed``: the step's :func:`sense`, when the caller has it already)."""
    robot, dt = ctx.robot, ctx.dt
    if sensed is None:
        sensed = _sense(ctx, cases, l0, carry)
    with jax.named_scope("plan_events"):
        lout = plan_events(ctx, cases, carry, sensed)
    with jax.named_scope("transition"):
        tr = _vm(lambda cr, s, lo: transition(ctx, cr, s, lo))(carry, sensed, lout)
    # Read by the connecting path, the command, the metrics and the carry: computed once.
    tr = computed_once(tr, ctx.t >= 0)
    with jax.named_scope("connecting_path"):
        conn = connecting_path(ctx, cases, sensed, tr)
    with jax.named_scope("command"):
        cmd = _vm(lambda c, s, tr_, a, cn: command(ctx, c, s, tr_, a, cn))(
            cases, sensed, tr, lout.a_along, conn
        )
    # Read by the plant and the metrics: computed once (without, its tension distribution and
    # torques were computed again inside the metric update's kernels: ~14 % of a step).
    cmd = computed_once(cmd, ctx.t >= 0)
    with jax.named_scope("plant_substeps"):
        pl = plant_substeps(ctx, cases, l0, carry, cmd)
    with jax.named_scope("update_metrics"):
        acc, since = _vm(lambda *a: update_metrics(ctx, *a))(cases, carry, tr, lout, conn, cmd, pl)
    new = Carry(
        plant=pl.state,
        taut=pl.taut,
        r_est=sensed.r_est,
        phase=tr.phase,
        line=tr.line,
        t_line=tr.t_line,
        t_hold=tr.t_hold,
        hold_target=tr.hold_target,
        exhausted=(carry.exhausted & ~sensed.restart) | tr.exhausted,
        timeout=carry.timeout | (sensed.timeout & sensed.end_connect),
        since_retight=since,
        acc=acc,
        seen2=carry.seen2 | sensed.restart,
    )
    if not record:
        return new, None
    nan = jnp.asarray(jnp.nan, robot.anchors.dtype)
    out = Trajectory(
        t=jnp.broadcast_to(ctx.t + dt, sensed.phase.shape),
        r=pl.state.r,
        v=pl.state.v,
        r_est=sensed.r_est,
        tau=pl.taus[-1],
        c=cmd.c,
        a_cmd=cmd.a,
        phase=tr.phase,
        lo=jnp.where(tr.in_line, lout.lo, nan),
        hi=jnp.where(tr.in_line, lout.hi, nan),
        v_perp=sensed.v_perp,
        taut=pl.tauts[-1] > 0,
    )
    return new, out


def _all_nominal(cases, t) -> jax.Array:
    r"""Whether no sample of the batch (batch axis last) has failed by ``t``: neither its
    failure nor a second one (NaN times count as failed)."""
    before = jnp.all(t < cases.t_fail)
    if cases.broken2 is not None:
        before = before & jnp.all((cases.broken2 < 0) | (t < cases.t_fail2))
    return before


def _nominal_step(ctx: StepContext, cases, l0, carry: Carry, sensed: Sensed) -> Carry:
    r""":func:`_step` of a batch none of whose samples has failed by the step's time
    (:func:`_all_nominal`), bitwise the same carry: the sensing ``sensed`` (the estimate is
    carried) and the prescribed motion at the end of the step (:func:`nominal_state`), the
    start's taut set (:func:`plant_substeps`); the phase, the line and the metric accumulators
    stay as they are (nothing is detected, planned or judged before the failure), and no
    re-tightening is counted. Neither the planner, the plant nor the metrics run."""
    with jax.named_scope("plant_substeps"):
        plant = _prescribed(ctx, cases, l0)
    return carry._replace(
        plant=plant,
        taut=jnp.ones_like(carry.taut),
        r_est=sensed.r_est,
        since_retight=_steps_since(carry.since_retight, False),
    )


@partial(jit_rollout, static_argnames=("record", "block"))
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
    default from the batch size; the planning pass takes at most :data:`PLAN_BLOCK`).
    Jitted; ``jax.grad`` / ``jax.jacfwd`` go through it.
    """
    cases = _as_batch(robot, cases)
    if cases.broken2 is not None:  # shapes are static: refused before tracing
        check_two_broken(robot.n_cables, "broken2")
    batch = cases.broken.shape[0]
    block = default_block(batch) if block is None else int(block)
    # Inside, the batch axis is last (BATCH): move it there once, and back at the end.
    # (A NamedTuple, not a FailureCase: its check of the point axis would see the batch axis.)
    cases = _BatchLast(
        *(
            None if getattr(cases, f) is None else jnp.moveaxis(getattr(cases, f), 0, -1)
            for f in _BatchLast._fields
        )
    )
    carry0, l0 = jax.vmap(lambda c: _init(robot, c, settings), in_axes=BATCH, out_axes=BATCH)(cases)

    def body(carry, k):
        ctx = _context(robot, settings, block, k)
        if record:  # the time series of the nominal steps too: every stage at every step
            return _step(ctx, cases, l0, carry, record)
        # Before the first failure of every sample, nothing but the sensing changes the carry
        # (the motion is prescribed, nothing is judged): a branch of the whole batch. The
        # sensing runs before it, for both branches (traced once: in each branch, it was a
        # tenth of the program that XLA compiles and rebuilds at every load).
        sensed = _sense(ctx, cases, l0, carry)
        return jax.lax.cond(
            _all_nominal(cases, ctx.t),
            lambda c, s: (_nominal_step(ctx, cases, l0, c, s), None),
            lambda c, s: _step(ctx, cases, l0, c, record, s),
            carry,
            sensed,
        )

    last, traj = jax.lax.scan(body, carry0, jnp.arange(settings.steps))
    summary = jax.vmap(lambda c, cr: finalize(c, settings, cr), in_axes=BATCH, out_axes=0)(
        cases, last
    )
    if record:  # (steps, ..., B) -> (B, steps, ...)
        traj = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, -1, 0), traj)
    return traj, summary


def _as_batch(robot, cases: FailureCase) -> FailureCase:
    dtype = robot.anchors.dtype
    two = cases.broken2 is not None
    t_fail = jnp.asarray(cases.t_fail, dtype)
    sp = jnp.asarray(cases.sp, dtype)
    return FailureCase(
        r_fail=jnp.asarray(cases.r_fail, dtype),
        v_fail=jnp.asarray(cases.v_fail, dtype),
        t_fail=t_fail,
        sp=sp,
        broken=jnp.asarray(cases.broken, jnp.int32),
        # A second failure: at the first's time and towards the same SP unless given.
        broken2=jnp.asarray(cases.broken2, jnp.int32) if two else None,
        t_fail2=(t_fail if cases.t_fail2 is None else jnp.asarray(cases.t_fail2, dtype))
        if two
        else None,
        sp2=(sp if cases.sp2 is None else jnp.asarray(cases.sp2, dtype)) if two else None,
    )


@jit_rollout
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
    :class:`~jaxcable.recovery.types.Summary` with leading axis ``B``.

    While a keeper of traced programs is installed (:func:`jaxcable.xla.keeping_programs`:
    the command line's commands), a top-level batch runs through the keeper's
    ``simulate_batch`` (:class:`jaxcable.runs.programs.ProgramStore`: the program kept on
    disk, bitwise the same summaries), so that a later process does not trace it again."""
    keeper = current_keeper()
    if getattr(keeper, "simulate_batch", None) is not None and not traced(robot, cases, settings):
        return keeper.simulate_batch(robot, cases, settings, devices=devices)
    fun, args, n = batch_program(robot, cases, settings, devices=devices)
    return batch_rows(fun(*args), n)


def batch_rows(summary, n: int):
    """The first ``n`` rows of a padded batch's ``summary`` (:func:`batch_program`); no slice
    where nothing was padded (an eager slice is a small compilation per shape)."""
    return jax.tree_util.tree_map(lambda x: x if x.shape[0] == n else x[:n], summary)


def batch_program(
    robot: CableRobot, cases: FailureCase, settings: Settings = DEFAULT_SETTINGS, *, devices=None
):
    r""":func:`simulate_batch` in parts: ``(fun, args, n)``, where ``fun(*args)`` (jitted) is
    the summary of the batch padded to a multiple of the devices (its first ``n`` rows are the
    batch's) and ``args = (robot, padded cases, settings)``. ``fun.mesh`` is the device mesh
    of the sharded program (None on one device). For keeping the traced program of a batch
    (:mod:`jaxcable.runs.programs`); nothing is traced here."""
    from jaxcable.parallel import batch_mesh, pad_to

    devs = jax.local_devices() if devices is None else list(devices)
    cases = _as_batch(robot, cases)
    n = cases.broken.shape[0]
    if len(devs) < 2:
        return _Program(_summary, None), (robot, cases, settings), n
    size = pad_to(n, len(devs))
    padded = jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)]) if size > n else x,
        cases,
    )
    mesh = batch_mesh(devs)
    return _Program(partial(_sharded, mesh=mesh), mesh), (robot, padded, settings), n


class _Program(NamedTuple):
    fun: object
    mesh: object

    def __call__(self, *args):
        return self.fun(*args)


def _summary(robot, cases, settings):
    return rollout(robot, cases, settings)[1]


@partial(jit_rollout, static_argnames=("mesh",))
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


def line_rollout(robot, r0, v0, sp, broken, settings: Settings = DEFAULT_SETTINGS) -> LineTrace:
    r"""The straight-line planner alone with ideal tracking: the end effector moves exactly with
    the commanded acceleration along the line (no plant, no lateral error), at the control rate,
    for ``settings.duration``; after the line it holds with PD on the SP. This isolates the
    three scenarios of Fig. 4 / Fig. 8. Jitted; ``broken`` (a 0-based index) is taken as int32,
    as in a case, so that a Python ``int`` and a case's cable run one compiled program."""
    return _line_rollout(robot, r0, v0, sp, jnp.asarray(broken, jnp.int32), settings)


@jit_rollout
def _line_rollout(robot, r0, v0, sp, broken, settings: Settings) -> LineTrace:
    dt = 1.0 / settings.rate
    dtype = robot.anchors.dtype
    lim = _limits_fn(robot, broken, settings)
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
