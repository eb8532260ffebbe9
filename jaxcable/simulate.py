r"""The recovery strategy end to end: one pure, jittable closed-loop rollout (paper section 4).

:func:`simulate` ``(robot, case, settings)`` runs robot, actuators and controller with a
``lax.scan`` over control steps (``rate`` Hz) and an inner ``lax.scan`` over ``substeps`` plant
steps per control period (:mod:`jaxcable.plant`; torques held between control steps). Shapes
are fixed and every branch is a ``jnp.where``, so ``jax.vmap`` over failure cases and
``jax.grad`` through robot parameters, the safe pose and the strategy's gains work.

Phases (``phase`` in the time series): 0 nominal, 1 connecting path, 2 straight line, 3 holding
at the SP.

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

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.connecting import connect_iterative, connect_lp, moving_frame
from jaxcable.kinematics import direct_kinematics, structure_matrix
from jaxcable.limits import limits_kernel
from jaxcable.planner import LineState, line_plan, line_plan_checked, line_step
from jaxcable.plant import PlantState, plant_step, rest_state
from jaxcable.robot import CableRobot

__all__ = ["FailureCase", "Settings", "Trajectory", "Summary", "simulate", "PHASES"]

PHASES = ("nominal", "connecting", "line", "hold")
#: The quality bar of the recovery: at the SP within this distance [m] and speed [m/s].
REACHED_POS, REACHED_SPEED = 5e-3, 1e-2


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FailureCase:
    r"""A failure: cable ``broken`` (0-based, an integer leaf so it can be vmapped) fails at
    ``t_fail`` [s] with the end effector at ``r_fail`` (3,) [m] moving at ``v_fail`` (3,) [m/s];
    the safe pose is ``sp`` (3,) [m]."""

    r_fail: jax.Array
    v_fail: jax.Array
    t_fail: jax.Array
    sp: jax.Array
    broken: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Settings:
    r"""Strategy and simulation settings. Floats are leaves (differentiable); the rest static.

    Attributes:
        connect_threshold: end of the connecting path, speed orthogonal to d [m/s].
        detection_delay: failure detection delay [s].
        max_connect_s: longest connecting path before the line starts anyway [s].
        kp, kd: PD gains of the nominal and hold phases [1/s^2, 1/s].
        kp_line, kd_line: gains of the line phase (along and across the line).
        limits_resolution: positions along the line are rounded down to this step for the
            acceleration limits [m] (0: exact position).
        stab_omega: constraint stabilisation of the plant [rad/s].
        connect: ``"lp"`` or ``"iterative"`` (static).
        limits_method: ``"exact"`` or ``"iterative"`` for the line's limits (static).
        rate: control rate [Hz]; substeps: plant steps per control step; duration: [s]
            (static: they fix the number of steps).
        max_replans: bound on new polynomials on the line (static).
        angles: rotations tried by the iterative connecting path (static).
    """

    connect_threshold: jax.Array = 0.01
    detection_delay: jax.Array = 0.0
    max_connect_s: jax.Array = 0.5
    kp: jax.Array = 400.0
    kd: jax.Array = 40.0
    kp_line: jax.Array = 400.0
    kd_line: jax.Array = 40.0
    limits_resolution: jax.Array = 0.0
    stab_omega: jax.Array = 200.0
    connect: str = _static("lp")
    limits_method: str = _static("exact")
    rate: float = _static(1000.0)
    substeps: int = _static(4)
    duration: float = _static(2.0)
    max_replans: int = _static(3)
    angles: int = _static(7)

    @property
    def steps(self) -> int:
        return int(round(self.duration * self.rate))


class Trajectory(NamedTuple):
    r"""Time series at the control rate (leading axis: steps). ``t`` [s]; ``r``, ``v`` true
    position and velocity (3,); ``r_est``; ``tau`` plant tensions (m,) [N] at the end of the
    control period; ``c`` applied torques (m,) [N m]; ``a_cmd`` (3,); ``phase``; ``lo``, ``hi``
    limits along the line (NaN outside the line phase); ``v_perp`` speed orthogonal to the
    direction of the SP; ``taut`` (m,)."""

    t: jax.Array
    r: jax.Array
    v: jax.Array
    r_est: jax.Array
    tau: jax.Array
    c: jax.Array
    a_cmd: jax.Array
    phase: jax.Array
    lo: jax.Array
    hi: jax.Array
    v_perp: jax.Array
    taut: jax.Array


class Summary(NamedTuple):
    r"""Scalars of a rollout (times in s, NaN if the event did not happen).

    ``reached_sp``: within 5 mm and 1 cm/s of the SP at the end. ``connecting_path_s``: from
    the detection to the start of the line; ``recovery_time_s``: from the failure to the end of
    the line (holding starts). Tensions: of the live cables after the failure, in the plant.
    ``limits_violated``: a live plant tension left ``[tau_min - 0.5, tau_max + 0.5]`` N after
    the failure, a commanded torque had to be saturated, the line crossed points with no
    admissible acceleration, or the connecting-path constraints could not be met. The counts
    say which (control steps); ``tension_clipped_steps`` counts commanded tensions clipped to
    their bounds (feedback terms asking slightly more than the cables give), not a
    violation."""

    reached_sp: jax.Array
    final_position_error_m: jax.Array
    final_speed_m_s: jax.Array
    connecting_path_s: jax.Array
    recovery_time_s: jax.Array
    min_live_tension_N: jax.Array
    max_live_tension_N: jax.Array
    max_abs_torque_Nm: jax.Array
    limits_violated: jax.Array
    tension_clipped_steps: jax.Array
    torque_saturated_steps: jax.Array
    plant_tension_violations: jax.Array
    connect_failed_steps: jax.Array
    line_infeasible_steps: jax.Array
    scenario: jax.Array
    replans: jax.Array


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


def simulate(robot: CableRobot, case: FailureCase, settings: Settings = Settings()):
    r"""Roll out the recovery of ``case`` (see the module docstring).

    Returns ``(Trajectory, Summary)``. Pure and jittable (``settings``' static fields fix the
    shapes): wrap it in ``jax.jit`` and ``jax.vmap`` over cases or robots as needed.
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
        r_est = direct_kinematics(robot.anchors, lengths, alive_c, gravity=robot.gravity,
                                  r0=carry.r_est, iterations=3)  # fmt: skip
        v_est = _velocity(robot, r_est, st.omega, alive_c)

        phase = jnp.where((carry.phase == 0) & detected, 1, carry.phase)
        _, _, _, v_perp = moving_frame(r_est, v_est, sp)
        since = t - (case.t_fail + settings.detection_delay)
        end_connect = (phase == 1) & ((v_perp < settings.connect_threshold)
                                      | (since >= settings.max_connect_s))  # fmt: skip
        # One planning search per step at most, for whichever plan may be due: the first line
        # when the connecting path ends (from the measured velocity), or the way back after a
        # stop past the SP (from rest; stops only happen at sv <= 0). lax.cond skips it
        # otherwise under jit; under vmap both branches run (correct, slower).
        sv = jnp.dot(v_est, carry.line.d)
        need = end_connect | ((phase == 2) & (sv <= 0))
        v_plan = jnp.where(end_connect, v_est, 0.0 * v_est)
        plan = jax.lax.cond(need, lambda: line_plan_checked(lim, r_est, v_plan, sp, t)[0],
                            lambda: carry.line)  # fmt: skip
        line = jax.tree_util.tree_map(lambda a, b: jnp.where(end_connect, a, b), plan,
                                      carry.line)  # fmt: skip
        phase = jnp.where(end_connect, 2, phase)
        t_line = jnp.where(end_connect, t, carry.t_line)

        # Line phase: limits at the measured speed, position rounded along the line.
        new_line, a_along, done, lo, hi = line_step(
            line, r_est, v_est, t, sp, lim, resolution=settings.limits_resolution,
            kp=settings.kp_line, kd=settings.kd_line, max_replans=settings.max_replans,
            back_plan=plan,
        )  # fmt: skip
        in_line = phase == 2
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
        a = jnp.select([phase == 0, phase == 1, (phase == 2) & ~to_hold],
                       [a_nom, a_conn, a_line], a_hold)  # fmt: skip
        phase = jnp.where(to_hold, 3, phase)

        tau_cmd, clipped = _distribute(robot, r_est, a, alive_c)
        tau_cmd = jnp.where((phase == 1) & conn.ok, conn.tau, tau_cmd)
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
            plant=st, r_est=r_est, phase=phase, line=line, t_line=t_line, t_hold=t_hold,
            clipped=carry.clipped + clipped, saturated=carry.saturated + sat,
            violations=carry.violations + jnp.any(bad),
            connect_failed=carry.connect_failed + ((phase == 1) & ~conn.ok),
            infeasible=carry.infeasible + (in_line & ~to_hold & ~jnp.isfinite(lo)),
            min_tau=jnp.fmin(carry.min_tau, jnp.nanmin(jnp.where(failed, tau_live, jnp.inf))),
            max_tau=jnp.fmax(carry.max_tau, jnp.nanmax(jnp.where(failed, tau_live, -jnp.inf))),
            max_c=jnp.maximum(carry.max_c, jnp.max(jnp.abs(c))),
        )  # fmt: skip
        out = Trajectory(
            t=t + dt, r=st.r, v=st.v, r_est=r_est, tau=taus[-1], c=c, a_cmd=a, phase=phase,
            lo=jnp.where(in_line, lo, nan), hi=jnp.where(in_line, hi, nan), v_perp=v_perp,
            taut=tauts[-1],
        )  # fmt: skip
        return new, out

    zero_i = jnp.zeros((), jnp.int32)
    carry0 = _Carry(
        plant=plant0, r_est=r_start, phase=zero_i, line=line0, t_line=nan, t_hold=nan,
        clipped=zero_i, saturated=zero_i, violations=zero_i, connect_failed=zero_i,
        infeasible=zero_i,
        min_tau=jnp.asarray(jnp.inf, dtype), max_tau=jnp.asarray(-jnp.inf, dtype),
        max_c=jnp.zeros((), dtype),
    )  # fmt: skip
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


def line_rollout(robot, r0, v0, sp, broken, settings: Settings = Settings()) -> LineTrace:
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
            line, r, v, t, sp, lim, resolution=settings.limits_resolution,
            kp=settings.kp_line, kd=settings.kd_line, max_replans=settings.max_replans,
        )  # fmt: skip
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
        out = (t, jnp.dot(sp - r, d_first), jnp.dot(v, d_first), jnp.dot(acc, d_first),
               jnp.where(done, jnp.nan, lo_1), jnp.where(done, jnp.nan, hi_1),
               new.mode)  # fmt: skip
        return (r_new, v_new, new, done), out

    (r, v, line, done), outs = jax.lax.scan(
        step, (r0, v0, line, jnp.asarray(False)), jnp.arange(settings.steps)
    )
    return LineTrace(*outs, scenario=line.scenario, replans=line.replans)
