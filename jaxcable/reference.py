r"""Independent NumPy + HiGHS references for the acceleration-limit LP (tests, benchmarks).

Nothing here is used by the engine. The LP is rebuilt from the paper's equations in NumPy
(eq. 1 for ``S``, eq. 7 for the torques with ``l'`` and ``l''`` of eqs. 12-13) and handed to
HiGHS, either through ``scipy.optimize.linprog(method="highs")`` or through ``highspy`` with a
reused model. Requires the test extras (``pip install -e .[test]``).

Variables ``x = (tau_live (k), a)``; the LP of eqs. 20-22:
``S tau - m a d = -m g``, ``tau_min <= tau <= tau_max``, and with actuator dynamics
``c_min <= c_l(tau_l, a) <= c_max`` for each live cable, with the bounds at the motors'
speeds ``omega = l'/rho`` when the robot has motor speed or power limits
(:func:`torque_bounds_np`, written out case by case here, independently of the engine).
"""

from __future__ import annotations

import numpy as np

from jaxcable.model.robot import CableRobot

__all__ = [
    "lp_data",
    "limits_linprog",
    "HighsLimits",
    "limits_highs",
    "torque_bounds_np",
    "lcp_tensions",
    "integrate_plant",
]


def torque_bounds_np(c_min, c_max, omega_0, p_max, omega) -> tuple[np.ndarray, np.ndarray]:
    r"""The torque bounds of motors turning at ``omega`` [rad/s] (docs/conventions.md, "Motor
    speed and power limits"), in NumPy, one motor at a time: motoring (torque in the
    direction of motion) falls linearly to zero at ``|omega| = omega_0``, braking is unchanged;
    ``|c omega| <= p_max``."""
    shape = np.broadcast_shapes(*(np.shape(x) for x in (c_min, c_max, omega_0, p_max, omega)))
    c_min, c_max, omega_0, p_max, omega = (
        np.broadcast_to(np.asarray(x, float), shape).ravel()
        for x in (c_min, c_max, omega_0, p_max, omega)
    )
    lo, hi = c_min.copy(), c_max.copy()
    for i in range(lo.size):
        w = omega[i]
        factor = 1.0 if np.isinf(omega_0[i]) else max(0.0, 1.0 - abs(w) / omega_0[i])
        if w > 0 and hi[i] > 0:  # paying out: positive torque is motoring
            hi[i] = hi[i] * factor
        elif w < 0 and lo[i] < 0:  # reeling in: negative torque is motoring
            lo[i] = lo[i] * factor
        if w != 0 and np.isfinite(p_max[i]):
            cap = p_max[i] / abs(w)
            hi[i] = min(hi[i], cap)
            lo[i] = max(lo[i], -cap)
    return lo.reshape(shape), hi.reshape(shape)


def lp_data(robot: CableRobot, r, d, v, broken, actuator: bool) -> tuple[np.ndarray, ...]:
    r"""Dense LP data ``(A_eq, b_eq, A_ub, b_ub, lb, ub)`` for one sample, in NumPy; ``broken``
    None, a 0-based index or a boolean mask ``(m,)`` of the broken cables (dropped)."""
    anchors = np.asarray(robot.anchors, float)
    m = anchors.shape[0]
    if broken is not None and np.ndim(broken) == 1:
        live = [i for i in range(m) if not bool(np.asarray(broken)[i])]
    else:
        live = [i for i in range(m) if i != broken]
    r, d, v = (np.asarray(x, float) for x in (r, d, v))
    d = d / np.linalg.norm(d)
    vec = anchors[live] - r
    length = np.linalg.norm(vec, axis=1)
    u = vec / length[:, None]  # eq. 1
    mass = float(robot.mass)
    g = np.asarray(robot.gravity, float)
    k = len(live)
    a_eq = np.hstack([u.T, -mass * d[:, None]])
    b_eq = -mass * g
    lb = np.append(np.asarray(robot.tau_min, float)[live], -np.inf)
    ub = np.append(np.asarray(robot.tau_max, float)[live], np.inf)
    if not actuator:
        return a_eq, b_eq, np.zeros((0, k + 1)), np.zeros(0), lb, ub
    rho = np.asarray(robot.rho, float)[live]
    jm = np.asarray(robot.jm, float)[live]
    b = np.asarray(robot.b, float)[live]
    # l' = -u.v ; l'' = -u.(a d) - u'.v with u' = -(I - u u^T) v / l   (eqs. 12-13)
    ld = -(u @ v)
    udot = -(v[None, :] - (u @ v)[:, None] * u) / length[:, None]
    ldd_const = -np.sum(udot * v[None, :], axis=1)
    ldd_a = -(u @ d)
    # eq. 7: c = jm/rho l'' + b/rho l' - rho tau  =  const + coef_a a - rho tau
    const = jm / rho * ldd_const + b / rho * ld
    coef_a = jm / rho * ldd_a
    rows = np.zeros((k, k + 1))
    rows[np.arange(k), np.arange(k)] = -rho
    rows[:, k] = coef_a
    c_min, c_max = torque_bounds_np(
        np.asarray(robot.c_min, float)[live],
        np.asarray(robot.c_max, float)[live],
        np.asarray(robot.omega_0, float)[live],
        np.asarray(robot.p_max, float)[live],
        ld / rho,  # motor speed omega = l'/rho (eq. 6)
    )
    a_ub = np.vstack([rows, -rows])  # c <= c_max ; -c <= -c_min
    b_ub = np.concatenate([c_max - const, -(c_min - const)])
    return a_eq, b_eq, a_ub, b_ub, lb, ub


def limits_linprog(
    robot: CableRobot, r, d, v, broken=None, actuator: bool = True
) -> tuple[float, float, bool]:
    r"""``(a_min, a_max, feasible)`` by ``scipy.optimize.linprog(method="highs")``."""
    from scipy.optimize import linprog

    a_eq, b_eq, a_ub, b_ub, lb, ub = lp_data(robot, r, d, v, broken, actuator)
    n = a_eq.shape[1]
    out = []
    for sign in (1.0, -1.0):  # min a, then max a
        c = np.zeros(n)
        c[-1] = sign
        res = linprog(
            c,
            A_ub=a_ub if len(b_ub) else None,
            b_ub=b_ub if len(b_ub) else None,
            A_eq=a_eq,
            b_eq=b_eq,
            bounds=list(zip(lb, ub, strict=True)),
            method="highs",
            options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
        )
        if res.status == 2:
            return np.nan, np.nan, False
        if res.status != 0:
            raise RuntimeError(f"linprog failed: {res.message}")
        out.append(res.x[-1])
    return out[0], out[1], True


class HighsLimits:
    r"""The same LP through ``highspy`` with one reused model (tests, benchmarks): 6-18x
    faster than :func:`limits_linprog` (whose ``scipy`` wrapper checks every option on every
    solve), to the same optimum (~1e-13 here).

    The model's structure is built for the first call's LP and again whenever the LP's shape
    changes (another live-cable count); each call with the same shape changes the matrix
    coefficients, bounds and objective in place and re-solves (warm start from the last basis).
    """

    def __init__(self, actuator: bool = True):
        import highspy

        self.actuator = actuator
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        self.h.setOptionValue("primal_feasibility_tolerance", 1e-10)
        self.h.setOptionValue("dual_feasibility_tolerance", 1e-10)
        self._inf = highspy.kHighsInf
        self._ok = highspy.HighsModelStatus.kOptimal
        self._infeasible = highspy.HighsModelStatus.kInfeasible
        self._shape = None  # the (rows, columns) of the model built

    def __call__(self, robot, r, d, v, broken) -> tuple[float, float, bool]:
        a_eq, b_eq, a_ub, b_ub, lb, ub = lp_data(robot, r, d, v, broken, self.actuator)
        a = np.vstack([a_eq, a_ub])
        row_lo = np.concatenate([b_eq, np.full(len(b_ub), -self._inf)])
        row_hi = np.concatenate([b_eq, b_ub])
        lb = np.where(np.isfinite(lb), lb, -self._inf)
        ub = np.where(np.isfinite(ub), ub, self._inf)
        n = a.shape[1]
        h = self.h
        if self._shape != a.shape:
            h.clearModel()
            h.addVars(n, lb, ub)
            nz = np.arange(n, dtype=np.int32)
            for i in range(a.shape[0]):
                h.addRow(row_lo[i], row_hi[i], n, nz, a[i])
            self._shape = a.shape
        else:
            h.changeColsBounds(n, np.arange(n, dtype=np.int32), lb, ub)
            h.changeRowsBounds(a.shape[0], np.arange(a.shape[0], dtype=np.int32), row_lo, row_hi)
            for i in range(a.shape[0]):
                for j in range(n):
                    h.changeCoeff(i, j, a[i, j])
        out = []
        for sign in (1.0, -1.0):
            h.changeColCost(n - 1, sign)
            h.run()
            status = h.getModelStatus()
            if status == self._infeasible:
                return np.nan, np.nan, False
            if status != self._ok:
                raise RuntimeError(f"highspy: {h.modelStatusToString(status)}")
            out.append(h.getSolution().col_value[n - 1])
        return out[0], out[1], True


def limits_highs(robot: CableRobot, r, d, v, broken=None, actuator: bool = True) -> np.ndarray:
    r"""HiGHS's ``(a_min, a_max, feasible)`` of each case of a batch ``r, d, v`` (``(n, 3)``),
    shape ``(n, 3)``, through one reused :class:`HighsLimits` model; ``broken`` is one index
    or mask for all cases, or one mask per case (``(n, m)``)."""
    solve = HighsLimits(actuator=actuator)
    per_case = np.ndim(broken) == 2
    return np.array(
        [
            solve(robot, *x, broken[i] if per_case else broken)
            for i, x in enumerate(zip(r, d, v, strict=True))
        ]
    )


def lcp_tensions(
    robot: CableRobot, r, v, theta, omega, c, l0, alive, stab_omega, iterations: int = 20000
) -> np.ndarray:
    r"""The plant's cable tensions (:mod:`jaxcable.plant`) by projected Gauss-Seidel on the
    LCP ``tau >= 0, A tau - b >= 0, tau . (A tau - b) = 0`` in NumPy (an independent method:
    iterative, no enumeration). ``A`` is positive definite, so it converges to the solution."""
    a = np.asarray(robot.anchors, float)
    r, v = np.asarray(r, float), np.asarray(v, float)
    rho, jm, b = (np.asarray(getattr(robot, k), float) for k in ("rho", "jm", "b"))
    g = np.asarray(robot.gravity, float)
    mass = float(robot.mass)
    vec = a - r
    length = np.linalg.norm(vec, axis=1)
    u = vec / length[:, None]
    ldot = -(u @ v)
    gap = length - np.asarray(l0) - rho * np.asarray(theta)
    gap_rate = ldot - rho * np.asarray(omega)
    beta = -2 * stab_omega * gap_rate - stab_omega**2 * gap
    q = -(u @ g) + (v @ v - ldot**2) / length - rho * (np.asarray(c) - b * np.asarray(omega)) / jm
    rhs = q - beta
    big_a = (u @ u.T) / mass + np.diag(rho**2 / jm)
    from jaxcable.recovery.plant import SLACK_TOL

    active = (np.asarray(alive) > 0) & (gap > -SLACK_TOL)
    # Plain Python floats (m <= 8: a NumPy call per entry costs more than the arithmetic).
    rows, rhs_, m = big_a.tolist(), rhs.tolist(), len(a)
    tau = [0.0] * m
    for _ in range(iterations):
        before = list(tau)
        for i in np.flatnonzero(active).tolist():
            row = rows[i]
            res = rhs_[i]
            for k in range(m):
                if k != i:
                    res -= row[k] * tau[k]
            tau[i] = max(0.0, res / row[i])
        if tau == before:  # a fixed point: every further sweep is the same
            break
    return np.array(tau)


def integrate_plant(
    robot: CableRobot, r, v, theta, omega, l0, torques, alive, dt, substeps, stab_omega, **lcp
):
    r"""The plant (:mod:`jaxcable.recovery.plant`) integrated in NumPy with the reference
    tensions (:func:`lcp_tensions`): semi-implicit Euler (eqs. 5, 15), ``substeps`` steps of
    ``dt / substeps`` per period with the torques ``torques[k]`` (m,) held and the cables
    ``alive[k]`` (m,) (0: broken; its motor gets no torque). From the state ``(r, v, theta,
    omega)``; returns the positions, velocities and tensions (of the last substep) at the end of
    each period, ``(K, 3), (K, 3), (K, m)``."""
    r, v = np.asarray(r, float), np.asarray(v, float)
    th, om = np.asarray(theta, float), np.asarray(omega, float)
    a = np.asarray(robot.anchors, float)
    rho, jm, b = (np.asarray(getattr(robot, k), float) for k in ("rho", "jm", "b"))
    g, mass = np.asarray(robot.gravity, float), float(robot.mass)
    h = dt / substeps
    rs, vs, taus = [], [], []
    for c, live in zip(np.asarray(torques, float), np.asarray(alive, float), strict=True):
        c = c * live
        for _ in range(substeps):
            tau = lcp_tensions(robot, r, v, th, om, c, l0, live, stab_omega, **lcp)
            vec = a - r
            u = vec / np.linalg.norm(vec, axis=1)[:, None]
            v = v + h * (tau @ u / mass + g)
            om = om + h * (-b * om + c + rho * tau) / jm
            r, th = r + h * v, th + h * om
        rs.append(r)
        vs.append(v)
        taus.append(tau)
    return np.array(rs), np.array(vs), np.array(taus)


def connect_lp_highs(robot: CableRobot, r, v, sp, broken: int, actuator: bool = True):
    r"""The connecting-path LP of :func:`jaxcable.connecting.connect_lp` in tension space,
    solved by HiGHS: ``max -f.y' - TIE f.x'`` s.t. ``f.x' >= 0``, ``f.z' = 0``, tension bounds,
    the broken cable at zero, torque rows. Returns ``(force, tau)`` or None if infeasible."""
    from scipy.optimize import linprog

    from jaxcable.recovery.connecting import TIE, moving_frame

    d, y, z, _ = (np.asarray(x) for x in moving_frame(*(np.asarray(x) for x in (r, v, sp))))
    a = np.asarray(robot.anchors, float)
    r, v = np.asarray(r, float), np.asarray(v, float)
    vec = a - r
    length = np.linalg.norm(vec, axis=1)
    u = vec / length[:, None]
    s = u.T
    mass = float(robot.mass)
    mg = mass * np.asarray(robot.gravity, float)
    rho, jm, b = (np.asarray(getattr(robot, k), float) for k in ("rho", "jm", "b"))
    k = jm / rho
    uv = u @ v
    kappa = k * (-(v @ v - uv**2) / length) + b / rho * uv
    # c = -(k/m) u.(S tau + m g) - kappa - rho tau
    big_c = -(k / mass)[:, None] * (u @ s) - np.diag(rho)
    c0 = -(k / mass) * (u @ mg) - kappa
    a_ub, b_ub = [-(d @ s)], [d @ mg]
    c_lo, c_hi = torque_bounds_np(robot.c_min, robot.c_max, robot.omega_0, robot.p_max, -uv / rho)
    if actuator:
        for i in range(len(a)):
            if i == broken:
                continue
            a_ub += [big_c[i], -big_c[i]]
            b_ub += [c_hi[i] - c0[i], c0[i] - c_lo[i]]
    bounds = [
        (0.0, 0.0) if i == broken else (float(robot.tau_min[i]), float(robot.tau_max[i]))
        for i in range(len(a))
    ]
    res = linprog(
        y @ s + TIE * (d @ s),
        A_ub=np.array(a_ub, float),
        b_ub=np.array(b_ub, float),
        A_eq=(z @ s)[None, :],
        b_eq=[-(z @ mg)],
        bounds=bounds,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10},
    )
    if res.status == 2:
        return None
    if res.status != 0:
        raise RuntimeError(f"linprog: {res.message}")
    return s @ res.x + mg, res.x


def limits_iterative_scan(p, iterations: int = 40, shrink: float = 0.9):
    r"""The paper's iterative limits (section 3.2.2) by checking every candidate in turn: the
    reference for :func:`jaxcable.limits.iterative.limits_iterative`, which finds the first
    passing candidate in closed form. Same inputs and outputs (a
    :class:`~jaxcable.limits.problem.LineProblem` of one sample)."""
    import jax.numpy as jnp

    from jaxcable.limits.exact import limits_four, limits_three, limits_zonotope
    from jaxcable.limits.iterative import _passes
    from jaxcable.limits.problem import stacked

    k = len(p.u)
    solver = {3: limits_three, 4: limits_four}.get(k, limits_zonotope)
    a0_min, a0_max, ok0 = solver(p, actuator=False)
    p = stacked(p)
    a0_min = jnp.where(ok0, a0_min, 0.0)
    a0_max = jnp.where(ok0, a0_max, 0.0)
    ref = 0.5 * (a0_min + a0_max)
    factors = shrink ** jnp.arange(iterations, dtype=p.u.dtype)
    cand_max = ref + (a0_max - ref) * factors
    cand_min = ref + (a0_min - ref) * factors
    pass_max = _passes(p, cand_max)
    pass_min = _passes(p, cand_min)
    a_max = cand_max[jnp.argmax(pass_max)]
    a_min = cand_min[jnp.argmax(pass_min)]
    feasible = ok0 & jnp.any(pass_max) & jnp.any(pass_min)
    nan = jnp.asarray(jnp.nan, p.u.dtype)
    return jnp.where(feasible, a_min, nan), jnp.where(feasible, a_max, nan), feasible
