r"""The connecting path (paper section 3.1): turn the velocity towards the safe pose.

Moving frame (eqs. 8-9): ``x'`` points from the end effector to the SP (the direction ``d``),
``y'`` along the velocity component orthogonal to it (so ``v'_y >= 0`` and ``v'_z = 0``),
``z' = x' x y'``. We build the orthonormal frame directly; it equals ``R = Rz Ry Rx`` of eq. 8.

Two strategies give the total force ``f = S tau + m g`` (weight included) to apply:

* :func:`connect_lp`: the LP of eq. 18, our reading (``shared/PAPER-NOTES.md``): maximise the
  braking force ``-f'_y`` subject to ``f'_x >= 0``, ``f'_z = 0``, tension bounds, the broken
  cable at zero and the torque rows of eq. 17 (``c = c0 + C tau`` at the current ``r``, ``v``,
  with ``r'' = f/m``) within ``[c_min, c_max]`` (the bounds at the motors' speeds when the
  motor speed and power limits are on). With three live cables ``tau`` is an affine
  function of ``(p, q) = (f'_x, f'_y)``, so it is a 2-D LP over 13 half-planes, solved exactly by
  vertex enumeration (every pair of rows; fixed shape). Regulariser: ties in ``-f'_y`` are broken
  towards the smallest ``f'_x`` (objective ``-f'_y - 1e-6 f'_x``): the least push towards the SP
  that brakes as hard, which keeps the straight line's entry speed low.
* :func:`connect_iterative`: the paper's real-time method of section 3.1.2. Rotate the frame
  about ``z'`` by ``phi`` (90 deg first: ``x''`` opposes ``v'_y``), evaluate the largest force
  along ``x''`` with tension bounds only (the "fast WEC": :func:`jaxcable.limits_kernel` with
  ``actuator=False``), check the torques of eq. 17 at those tensions, and try smaller angles
  (``angles`` steps down to 0 deg) until they hold. If no angle passes, the exact torque-aware
  largest force along the first direction that has one is used (``fallback=True``; it meets
  the limits, so ``ok`` stays True: changed in 0.3, where 0.2 flagged every fallback
  ``ok=False`` and the rollout counted it as a violation).

Both return :class:`Connect`: the force, the tensions and whether the constraints could be met.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcable.errors import InputError
from jaxcable.limits.api import Limits, planning_limits
from jaxcable.limits.exact import actuator_flag, pick_actuator
from jaxcable.model.robot import CableRobot, motor_speed, speed_torque_bounds
from jaxcable.model.vectors import cross3, insert_live, mdot, pairs, safe_sqrt, select_live, solve3

__all__ = ["Connect", "moving_frame", "connect_lp", "connect_iterative", "live_indices"]

#: Tie-break weight on f'_x in the LP objective (see the module docstring).
TIE = 1e-6


class Connect(NamedTuple):
    r"""``force`` (3,) total force [N] (``m r'' = force``), ``tau`` (m,) tensions [N] (zero for
    the broken cable), ``ok`` whether every constraint holds, ``angle`` the rotation used [rad]
    (iterative; pi/2 for the LP), ``fallback`` whether the iterative method's fallback force was
    used (no rotation passed; the fallback is within the limits when ``ok``)."""

    force: jax.Array
    tau: jax.Array
    ok: jax.Array
    angle: jax.Array
    fallback: jax.Array


def _unit(x, fallback):
    n2 = mdot(x, x)
    ok = n2 > 1e-30
    n = safe_sqrt(n2)  # exact where ok; no inner where that XLA could evaluate apart
    return jnp.where(ok, x / jnp.maximum(n, 1e-15), fallback), jnp.where(ok, n, 0.0)


def moving_frame(r, v, sp):
    r"""``(x', y', z', v'_y)``: the frame of eqs. 8-9 and the unwanted speed ``v'_y >= 0``."""
    d, _ = _unit(sp - r, jnp.array([1.0, 0.0, 0.0], r.dtype))
    vperp = v - mdot(v, d) * d
    # Any unit vector orthogonal to d when v is along d (v'_y = 0: nothing to brake).
    helper = jnp.where(jnp.abs(d[2]) < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0, 0]))
    other = cross3(helper.astype(r.dtype), d)
    other, _ = _unit(other, jnp.array([0.0, 1.0, 0.0], r.dtype))
    y, vy = _unit(vperp, other)
    return d, y, cross3(d, y), vy


def live_indices(m: int, broken) -> jax.Array:
    """Indices of the ``m - 1`` live cables (``broken`` may be traced)."""
    j = jnp.arange(m - 1)
    return j + (j >= broken)


def _live_data(robot: CableRobot, r, v, broken):
    m = robot.n_cables
    if m - 1 != 3:
        raise InputError(
            f"anchors: the connecting path handles 3 live cables (a 4-cable robot with one "
            f"broken); this robot has {m} cables",
            field="anchors",
        )

    def live(x):  # x[live_indices(m, broken)] by selects (a traced gather is a kernel)
        return jnp.stack(select_live([x[c] for c in range(m)], broken))

    vec = live(robot.anchors) - r[None, :]
    length = jnp.sqrt(mdot(vec, vec))
    u = vec / length[:, None]  # (3 live, 3): rows u_l (eq. 1)
    par = {
        f: live(getattr(robot, f))
        for f in ("tau_min", "tau_max", "rho", "jm", "b", "c_min", "c_max", "omega_0", "p_max")
    }
    k = par["jm"] / par["rho"]
    uv = u @ v
    # The torque bounds at the motors' speeds (the static bounds when the limits are off).
    par["c_min"], par["c_max"] = speed_torque_bounds(
        par["c_min"], par["c_max"], par["omega_0"], par["p_max"], motor_speed(par["rho"], uv)
    )
    udot_v = -(mdot(v, v) - uv * uv) / length  # u'.v (eq. 13)
    kappa = k * udot_v + par["b"] / par["rho"] * uv  # c = -k u.r'' - kappa - rho tau (eq. 7)
    return u, par, k, kappa


def _all_cables(tau_live, broken):
    """The live cables' ``tau_live`` (3,) as ``(m,)`` with 0 at ``broken`` (selects, no scatter)."""
    zero = jnp.zeros((), tau_live.dtype)
    return jnp.stack(insert_live([tau_live[j] for j in range(tau_live.shape[0])], broken, zero))


def _vertex_rtol(dtype) -> float:
    r"""The slack a vertex of the connecting LP may miss a row by, relative to ``1 + |gamma|``:
    1e-9 in float64 (as before); in float32 a vertex's slack carries rounding of ~``eps``
    times the rows' terms (tensions of ~100 N), far above 1e-9, and with 1e-9 most vertices
    failed (on 16 states of ``failure_study_small.toml``, 1 clean in float32 against 15 in
    float64), so 1e3 ``eps`` there (1.2e-4)."""
    return max(1e-9, 1e3 * float(jnp.finfo(dtype).eps))


def _tensions(u, rhs):
    """``tau`` with ``S tau = rhs`` for the 3 live cables (``S`` has columns ``u_l``)."""
    return solve3(u.T, rhs)


def connect_lp(robot: CableRobot, r, v, sp, broken, *, actuator=True) -> Connect:
    r"""The connecting-path LP (eq. 18, our reading) at one state; see the module docstring.
    ``actuator``: a bool, or a traced boolean shared by the batch (the planning variant as
    data; :mod:`jaxcable.limits.exact`)."""
    d, y, _, _ = moving_frame(r, v, sp)
    u, par, k, kappa = _live_data(robot, r, v, broken)
    mg = robot.mass * robot.gravity
    tg, td, ty = _tensions(u, -mg), _tensions(u, d), _tensions(u, y)
    # Rows alpha p + beta q <= gamma over (p, q) = (f.x', f.y').
    ud, uy = u @ d, u @ y
    rows = [
        (td, ty, par["tau_max"] - tg),
        (-td, -ty, tg - par["tau_min"]),
    ]
    if actuator_flag(actuator) is not False:
        # c = -(k/m) u.f - kappa - rho tau, affine in (p, q).
        cp = -(k / robot.mass) * ud - par["rho"] * td
        cq = -(k / robot.mass) * uy - par["rho"] * ty
        c0 = -kappa - par["rho"] * tg
        torque = [(cp, cq, par["c_max"] - c0), (-cp, -cq, c0 - par["c_min"])]
        # A traced ``actuator`` (the planning variant as data): where False, copies of the
        # tension rows, which move no vertex's score (the same rows as without).
        rows += pick_actuator(actuator, torque, list(rows))
    alpha = jnp.concatenate([x[0] for x in rows] + [jnp.array([-1.0], r.dtype)])
    beta = jnp.concatenate([x[1] for x in rows] + [jnp.array([0.0], r.dtype)])
    gamma = jnp.concatenate([x[2] for x in rows] + [jnp.array([0.0], r.dtype)])
    # Every pair of rows (i < j) meets at a vertex candidate.
    (a_i, a_j), (b_i, b_j), (g_i, g_j) = pairs(alpha), pairs(beta), pairs(gamma)
    det = a_i * b_j - a_j * b_i
    scale = jnp.sqrt((a_i**2 + b_i**2) * (a_j**2 + b_j**2))
    good = jnp.abs(det) > 1e-12 * scale
    det_s = jnp.where(good, det, 1.0)  # safe: no inf/NaN in unselected vertices (gradients)
    p = (g_i * b_j - g_j * b_i) / det_s
    q = (a_i * g_j - a_j * g_i) / det_s
    slack = gamma[None, :] - alpha[None, :] * p[:, None] - beta[None, :] * q[:, None]
    tol = _vertex_rtol(r.dtype) * (1.0 + jnp.abs(gamma))[None, :]
    feasible = good & jnp.all(slack >= -tol, axis=1)
    score = jnp.where(feasible, -q - TIE * p, -jnp.inf)
    best = jnp.argmax(score)
    ok = jnp.any(feasible)
    pb, qb = jnp.where(ok, p[best], 0.0), jnp.where(ok, q[best], 0.0)
    force = jnp.where(ok, pb * d + qb * y, 0.0 * d)
    tau_live = tg + pb * td + qb * ty
    tau = _all_cables(jnp.where(ok, tau_live, 0.0), broken)
    return Connect(
        force=force,
        tau=tau,
        ok=ok,
        angle=jnp.asarray(jnp.pi / 2, r.dtype),
        fallback=jnp.zeros((), bool),
    )


@jax.jit
def _fast_and_exact(robot, r, dirs, v, broken) -> tuple[Limits, Limits]:
    r"""The fast WEC (no torque rows) and the exact limits along every direction of ``dirs``, in
    one vmapped call of one kernel: the torque rows as data (:mod:`jaxcable.limits.exact`), not
    two copies of the kernel. (Jitted: an eager call compiles once.)"""
    n = dirs.shape[0]
    with_rows = jnp.repeat(jnp.array([False, True]), n)
    both = jax.vmap(
        lambda act, dd: planning_limits(robot, r, dd, v, broken, actuator=act, iterative=False)
    )(with_rows, jnp.concatenate([dirs, dirs]))
    return tuple(Limits(*(x[i * n : (i + 1) * n] for x in both)) for i in (0, 1))


def connect_iterative(
    robot: CableRobot, r, v, sp, broken, *, angles: int = 7, actuator=True
) -> Connect:
    r"""The paper's real-time connecting path (section 3.1.2); see the module docstring.

    ``angles`` (static): the rotations tried, ``pi/2 (1 - j/(angles-1))`` for ``j = 0..``."""
    if angles < 2:
        raise InputError(
            f"angles: expected at least 2 rotations to try, got {angles}", field="angles"
        )
    d, y, _, _ = moving_frame(r, v, sp)
    u, par, k, kappa = _live_data(robot, r, v, broken)
    phi = (jnp.pi / 2) * (1.0 - jnp.arange(angles, dtype=r.dtype) / (angles - 1))
    dirs = jnp.cos(phi)[:, None] * d[None, :] - jnp.sin(phi)[:, None] * y[None, :]
    fast, exact = _fast_and_exact(robot, r, dirs, v, jnp.asarray(broken))
    mg = robot.mass * robot.gravity
    a = jnp.where(fast.feasible, fast.a_max, 0.0)
    force = robot.mass * a[:, None] * dirs
    tau = jax.vmap(lambda f: _tensions(u, f - mg))(force)  # (angles, 3)
    c = -(k / robot.mass)[None, :] * (force @ u.T) - kappa[None, :] - par["rho"][None, :] * tau
    tol = 1e-9 * (1.0 + jnp.abs(par["c_min"]))
    lo_c, hi_c = (par["c_min"] - tol)[None, :], (par["c_max"] + tol)[None, :]
    torque_ok = jnp.all((c >= lo_c) & (c <= hi_c), axis=1)
    passed = fast.feasible & (fast.a_max > 0) & pick_actuator(actuator, torque_ok, True)
    first = jnp.argmax(passed)
    found = jnp.any(passed)
    # Fallback: the torque-aware largest force along the first direction that has one. It
    # meets the tension and torque limits (the exact limits, eqs. 17 and 20-22), so it is no
    # violation (0.2 flagged it ok=False); only when no direction has one is ok False.
    fb_ok = exact.feasible & (exact.a_max > 0)
    fb = jnp.argmax(fb_ok)
    a_fb = jnp.where(fb_ok[fb], exact.a_max[fb], 0.0)
    f_fb = robot.mass * a_fb * dirs[fb]
    f = jnp.where(found, force[first], f_fb)
    tau_live = _tensions(u, f - mg)
    tau_all = _all_cables(tau_live, broken)
    return Connect(
        force=f,
        tau=tau_all,
        ok=found | fb_ok[fb],
        angle=jnp.where(found, phi[first], phi[fb]),
        fallback=~found,
    )
