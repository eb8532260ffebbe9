r"""The recovery strategy end to end: one pure, jittable closed-loop rollout (paper section 4).

:func:`simulate` ``(robot, case, settings)`` runs robot, actuators and controller with a
``lax.scan`` over control steps (``rate`` Hz) and an inner ``lax.scan`` over ``substeps`` plant
steps per control period (:mod:`jaxcable.plant`; torques held between control steps). Shapes
are fixed and every branch is a ``jnp.where``, so ``jax.vmap`` over failure cases and
``jax.grad`` through robot parameters, the safe pose and the strategy's gains work.

Phases (``phase`` in the time series, :class:`~jaxcable.recovery.types.Phase`): NOMINAL,
CONNECTING (the connecting path), LINE (the straight line), HOLD (holding at the SP).

* **Nominal** (before the failure is detected): the end effector follows the paper's blue line,
  ``r(t) = r_fail + v_fail (t - t_fail)`` at constant velocity, with PD feedback. Tension
  distribution for the redundant 4-cable robot: the tensions closest to the middle of
  ``[tau_min, tau_max]`` that produce the commanded force (``tau = tau_mid + S^+ (w - S
  tau_mid)``, the minimum-norm correction; unique when three cables are live), clipped to the
  bounds.
* **Failure** at ``t_fail``: the broken cable's tension drops to zero and its motor is decoupled
  with zero torque, in the plant at once; the controller learns it ``detection_delay`` later.
* **Connecting path** (:mod:`jaxcable.connecting`, LP or the paper's iterative method) until the
  speed orthogonal to the direction of the SP is below ``connect_threshold`` (or
  ``max_connect_s`` has passed, flagged).
* **Straight line** (:mod:`jaxcable.planner`) from the position at the end of the connecting
  path, with lateral PD feedback that keeps the end effector on the line.
* **Hold**: PD on the SP.

Every phase yields a commanded acceleration ``a`` (eq. 24: the line's acceleration along ``d``
in the absolute frame); tensions from the distribution above (clipped to their bounds), and
motor torques from eq. 7 with ``l'' = -u . a' - u' . v`` (clipped to ``[c_min, c_max]``), where
``a' = (S tau)/m + g`` is the acceleration the clipped tensions actually give (equal to ``a``
when nothing is clipped). So the
commands respect their limits at every control step; a clip is counted, and the plant's own
tensions are checked against the bounds (counted, never hidden).

Sensing (section 4.1): encoders give the motor angles and speeds; the controller gets the
position by direct kinematics of the live cables' lengths
(:func:`jaxcable.kinematics.direct_kinematics`, warm-started at the last estimate) and the
velocity from the motor speeds by least squares on ``l' = -S^T v``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.limits.api import limits_kernel
from jaxcable.model.kinematics import direct_kinematics, structure_matrix
from jaxcable.model.robot import CableRobot
from jaxcable.recovery.connecting import connect_iterative, connect_lp, moving_frame
from jaxcable.recovery.planner import LineState, line_plan, line_plan_checked, line_step
from jaxcable.recovery.plant import PlantState, plant_step, rest_state
from jaxcable.recovery.types import (
    REACHED_POS,
    REACHED_SPEED,
    FailureCase,
    Phase,
    Settings,
    Summary,
    Trajectory,
)

__all__ = ["simulate", "line_rollout", "LineTrace"]

#: The defaults of :class:`Settings` (the paper case's strategy and simulation).
DEFAULT_SETTINGS = Settings()


class _Carry(NamedTuple):
    plant: PlantState
    r_est: jax.Array
    phase: jax.Array
    line: LineState
    t_line: jax.Array
    t_hold: jax.Array
    clipped: jax.Array
    saturated: jax.Array
    violations: jax.Array
    connect_failed: jax.Array
    infeasible: jax.Array
    min_tau: jax.Array
    max_tau: jax.Array
    max_c: jax.Array


def _distribute(robot, r, a, alive):
    r"""Tensions for the force ``m (a - g)`` closest to the middle of the bounds (live cables),
    and whether they had to be clipped."""
    s = structure_matrix(robot.anchors, r) * alive[None, :]
    mid = 0.5 * (robot.tau_min + robot.tau_max) * alive
    w = robot.mass * (a - robot.gravity)
    corr = jnp.linalg.solve(s @ s.T, w - s @ mid)
    tau = mid + s.T @ corr
    lo, hi = robot.tau_min * alive, robot.tau_max * alive
    clipped = jnp.any((tau < lo - 1e-6) | (tau > hi + 1e-6))
    return jnp.clip(tau, lo, hi), clipped


def _torques(robot, r, v, a, tau, alive):
    r"""Eq. 7 with ``l'' = -u . a - u' . v`` (the commanded acceleration), clipped."""
    vec = robot.anchors - r[None, :]
    length = jnp.sqrt(jnp.sum(vec * vec, axis=1))
    u = vec / length[:, None]
    uv = u @ v
    ldot = -uv
    lddot = -(u @ a) + (jnp.sum(v * v) - uv * uv) / length  # -u'.v = |v_perp|^2 / l
    c = robot.jm / robot.rho * lddot + robot.b / robot.rho * ldot - robot.rho * tau
    sat = jnp.any(alive * ((c < robot.c_min - 1e-9) | (c > robot.c_max + 1e-9)) > 0)
    return jnp.clip(c, robot.c_min, robot.c_max) * alive, sat


def _velocity(robot, r, omega, alive):
    """Least-squares velocity from the motor speeds: ``-S^T v = rho omega`` (live cables)."""
    s = structure_matrix(robot.anchors, r) * alive[None, :]
    return jnp.linalg.solve(s @ s.T, -(s @ (robot.rho * omega * alive)))


def _limits(robot, r, d, v, broken, method):
    lim = limits_kernel(robot, r, d, v, broken, actuator=True, method=method)
    return lim.a_min, lim.a_max


@jax.jit
def simulate(robot: CableRobot, case: FailureCase, settings: Settings = DEFAULT_SETTINGS):
    r"""Roll out the recovery of ``case`` (see the module docstring).

    Returns ``(Trajectory, Summary)``. Jitted (``settings``' static fields fix the shapes and
    are part of the compilation key); ``jax.vmap`` over cases or robots and ``jax.grad``
    through any float go through it.
    """
    m = robot.n_cables
    dt = 1.0 / settings.rate
    h = dt / settings.substeps
    dtype = robot.anchors.dtype
    broken = jnp.asarray(case.broken)
    alive_after = (jnp.arange(m) != broken).astype(dtype)
    ones = jnp.ones(m, dtype)
    r_start = case.r_fail - case.v_fail * case.t_fail
    plant0, l0 = rest_state(robot, r_start, case.v_fail)
    connect = {"lp": connect_lp, "iterative": connect_iterative}[settings.connect]
    kw = {"angles": settings.angles} if settings.connect == "iterative" else {}
    sp = case.sp
    nan = jnp.asarray(jnp.nan, dtype)
    line0 = line_plan(r_start, case.v_fail, sp, jnp.zeros((), dtype), jnp.ones((), dtype))

    def lim(r, d, v):
        return _limits(robot, r, d, v, broken, settings.limits_method)

    def control(carry: _Carry, k):
        t = k * dt
        failed = t >= case.t_fail
        detected = t >= case.t_fail + settings.detection_delay
        alive_p = jnp.where(failed, alive_after, ones)
        alive_c = jnp.where(detected, alive_after, ones)
        st = carry.plant
        lengths = l0 + robot.rho * st.theta
        r_est = direct_kinematics(
            robot.anchors, lengths, alive_c, gravity=robot.gravity, r0=carry.r_est, iterations=3
        )
        v_est = _velocity(robot, r_est, st.omega, alive_c)

        phase = jnp.where((carry.phase == Phase.NOMINAL) & detected, Phase.CONNECTING, carry.phase)
        _, _, _, v_perp = moving_frame(r_est, v_est, sp)
        since = t - (case.t_fail + settings.detection_delay)
        end_connect = (phase == Phase.CONNECTING) & (
            (v_perp < settings.connect_threshold) | (since >= settings.max_connect_s)
        )
        # One planning search per step at most, for whichever plan may be due: the first line
        # when the connecting path ends (from the measured velocity), or the way back after a
        # stop past the SP (from rest; stops only happen at sv <= 0). lax.cond skips it
        # otherwise under jit; under vmap both branches run (correct, slower).
        sv = jnp.dot(v_est, carry.line.d)
        need = end_connect | ((phase == Phase.LINE) & (sv <= 0))
        v_plan = jnp.where(end_connect, v_est, 0.0 * v_est)
        plan = jax.lax.cond(
            need, lambda: line_plan_checked(lim, r_est, v_plan, sp, t)[0], lambda: carry.line
        )
        line = jax.tree_util.tree_map(lambda a, b: jnp.where(end_connect, a, b), plan, carry.line)
        phase = jnp.where(end_connect, Phase.LINE, phase)
        t_line = jnp.where(end_connect, t, carry.t_line)

        # Line phase: limits at the measured speed, position rounded along the line.
        new_line, a_along, done, lo, hi = line_step(
            line,
            r_est,
            v_est,
            t,
            sp,
            lim,
            resolution=settings.limits_resolution,
            kp=settings.kp_line,
            kd=settings.kd_line,
            max_replans=settings.max_replans,
            back_plan=plan,
        )
        in_line = phase == Phase.LINE
        line = jax.tree_util.tree_map(lambda a, b: jnp.where(in_line, a, b), new_line, line)
        to_hold = in_line & done
        t_hold = jnp.where(to_hold & jnp.isnan(carry.t_hold), t, carry.t_hold)

        # Commanded accelerations of every phase; the phase picks one.
        r_ref = case.r_fail + case.v_fail * (t - case.t_fail)
        a_nom = settings.kp * (r_ref - r_est) + settings.kd * (case.v_fail - v_est)
        conn = connect(robot, r_est, v_est, sp, broken, **kw)
        a_conn = conn.force / robot.mass
        off = r_est - line.origin - jnp.dot(r_est - line.origin, line.d) * line.d
        v_off = v_est - jnp.dot(v_est, line.d) * line.d
        a_line = a_along * line.d - settings.kp_line * off - settings.kd_line * v_off
        a_hold = settings.kp * (sp - r_est) - settings.kd * v_est
        a = jnp.select(
            [phase == Phase.NOMINAL, phase == Phase.CONNECTING, in_line & ~to_hold],
            [a_nom, a_conn, a_line],
            a_hold,
        )
        phase = jnp.where(to_hold, Phase.HOLD, phase)

        tau_cmd, clipped = _distribute(robot, r_est, a, alive_c)
        tau_cmd = jnp.where((phase == Phase.CONNECTING) & conn.ok, conn.tau, tau_cmd)
        # The acceleration the (clipped) tensions give: the torques of eq. 7 are computed for
        # it, so that the plant's tensions follow the commanded ones instead of fighting them.
        s_est = structure_matrix(robot.anchors, r_est)
        a_ach = s_est @ (alive_c * tau_cmd) / robot.mass + robot.gravity
        c, sat = _torques(robot, r_est, v_est, a_ach, tau_cmd, alive_c)
        c = c * alive_p  # the broken motor is decoupled with zero torque from the failure on

        def sub(state, _):
            new, tau, taut = plant_step(robot, state, c, l0, alive_p, settings.stab_omega, h)
            return new, (tau, taut)

        st, (taus, tauts) = jax.lax.scan(sub, st, None, length=settings.substeps)
        live_after = failed & (alive_after > 0)
        tau_live = jnp.where(live_after[None, :], taus, jnp.nan)
        bad = (tau_live < robot.tau_min[None, :] - 0.5) | (tau_live > robot.tau_max[None, :] + 0.5)
        new = _Carry(
            plant=st,
            r_est=r_est,
            phase=phase,
            line=line,
            t_line=t_line,
            t_hold=t_hold,
            clipped=carry.clipped + clipped,
            saturated=carry.saturated + sat,
            violations=carry.violations + jnp.any(bad),
            connect_failed=carry.connect_failed + ((phase == Phase.CONNECTING) & ~conn.ok),
            infeasible=carry.infeasible + (in_line & ~to_hold & ~jnp.isfinite(lo)),
            min_tau=jnp.fmin(carry.min_tau, jnp.nanmin(jnp.where(failed, tau_live, jnp.inf))),
            max_tau=jnp.fmax(carry.max_tau, jnp.nanmax(jnp.where(failed, tau_live, -jnp.inf))),
            max_c=jnp.maximum(carry.max_c, jnp.max(jnp.abs(c))),
        )
        out = Trajectory(
            t=t + dt,
            r=st.r,
            v=st.v,
            r_est=r_est,
            tau=taus[-1],
            c=c,
            a_cmd=a,
            phase=phase,
            lo=jnp.where(in_line, lo, nan),
            hi=jnp.where(in_line, hi, nan),
            v_perp=v_perp,
            taut=tauts[-1],
        )
        return new, out

    zero_i = jnp.zeros((), jnp.int32)
    carry0 = _Carry(
        plant=plant0,
        r_est=r_start,
        phase=zero_i,
        line=line0,
        t_line=nan,
        t_hold=nan,
        clipped=zero_i,
        saturated=zero_i,
        violations=zero_i,
        connect_failed=zero_i,
        infeasible=zero_i,
        min_tau=jnp.asarray(jnp.inf, dtype),
        max_tau=jnp.asarray(-jnp.inf, dtype),
        max_c=jnp.zeros((), dtype),
    )
    last, traj = jax.lax.scan(control, carry0, jnp.arange(settings.steps))
    err = jnp.sqrt(jnp.sum((last.plant.r - sp) ** 2))
    speed = jnp.sqrt(jnp.sum(last.plant.v**2))
    t_detect = case.t_fail + settings.detection_delay
    summary = Summary(
        reached_sp=(err < REACHED_POS) & (speed < REACHED_SPEED),
        final_position_error_m=err,
        final_speed_m_s=speed,
        connecting_path_s=last.t_line - t_detect,
        recovery_time_s=last.t_hold - case.t_fail,
        min_live_tension_N=last.min_tau,
        max_live_tension_N=last.max_tau,
        max_abs_torque_Nm=last.max_c,
        limits_violated=(last.violations + last.saturated + last.infeasible + last.connect_failed)
        > 0,
        tension_clipped_steps=last.clipped,
        torque_saturated_steps=last.saturated,
        plant_tension_violations=last.violations,
        connect_failed_steps=last.connect_failed,
        line_infeasible_steps=last.infeasible,
        scenario=last.line.scenario,
        replans=last.line.replans,
    )
    return traj, summary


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
    b = jnp.asarray(broken)

    def lim(r, d, v):
        return _limits(robot, r, d, v, b, settings.limits_method)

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
