"""The redundant-cable kernels (:mod:`jaxcable.recovery.redundant`) against HiGHS.

Tension distribution (a QP) and connecting-path LP on 500 seeded random states per layout (the
6-cable hexagon and the 8-cable cube of ``layouts.py``) and number of broken cables (1, 2),
over 5 robots with randomised parameters per layout, infeasible states included; agreement with
the 3-live functions on the paper's robot; gradients against central differences; vmap
against a loop; float32.

References, rebuilt here in NumPy from the paper's equations (not from the engine's code):

* QP: HiGHS's QP solver (``highspy``, which also decides feasibility), then polished: the
  equality-constrained QP on HiGHS's active set solved by a KKT linear solve in NumPy and
  accepted only if it satisfies every KKT condition (bounds, multiplier signs) to ``KKT_TOL``.
  For infeasible forces, the box-constrained least-squares misfit by
  ``scipy.optimize.lsq_linear`` (BVLS).
* LP: ``scipy.optimize.linprog(method="highs")``.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import LAYOUT_BOXES, cube_robot, hexagon_robot, random_robot

import jaxcable as jc
from jaxcable.errors import InputError
from jaxcable.model.robot import PER_CABLE_FIELDS
from jaxcable.recovery.connecting import TIE, connect_lp
from jaxcable.recovery.redundant import Distribution, connect_lp_general, distribute_exact
from jaxcable.recovery.rollout import _distribute
from jaxcable.reference import torque_bounds_np

N_STATES = 500  # per layout and number of broken cables
N_ROBOTS = 5
# HiGHS solves to 1e-10 primal/dual feasibility here; the polished QP references and the LP
# vertices are exact to ~1e-13 of the scale (measured), the engine to ~1e-13 as well. Relative
# to the force scale (the largest tension bound, ~30-80 N).
REL_TOL = 1e-9
# KKT conditions of the polished QP reference (relative to the scale): above its rounding
# (~1e-14), far below HiGHS's own 1e-7 default tolerances.
KKT_TOL = 1e-10
# Float32 against float64, relative to the scale (80 N): ~1e4 float32 ulps. Measured on 2,000
# 8-cable states: tensions typically 1e-6, at most 6e-4 (three free cables nearly coplanar,
# lambda_min(S D S^T) = 4e-6, where the tensions are ill-conditioned); LP forces at most 5e-5.
F32_TOL = 1e-3

LAYOUTS = {"hex6": hexagon_robot, "cube8": cube_robot}
CASES = [(name, k) for name in LAYOUTS for k in (1, 2)]
IDS = [f"{name}-{k}broken" for name, k in CASES]
# The connecting path with torque rows everywhere; without them (one more program per layout)
# on the 8-cable layout only.
CONNECT_CASES = [(*c, True) for c in CASES] + [("cube8", 1, False), ("cube8", 2, False)]
CONNECT_IDS = [
    f"{n}-{k}broken-{'actuator' if act else 'no-actuator'}" for n, k, act in CONNECT_CASES
]


def random_masks(m, k, n, rng):
    """``(n, m)`` masks of the broken cables, ``k`` broken each (a random set per state)."""
    out = np.zeros((n, m))
    for i in range(n):
        out[i, rng.choice(m, size=k, replace=False)] = 1.0
    return out


# One program per cable count: the robot and the states are arguments (traced).
@functools.partial(jax.jit, static_argnames="fallback")
def _dist_batch(robot, r, a, alive, fallback=True):
    return jax.vmap(lambda r_, a_, al: distribute_exact(robot, r_, a_, al, fallback=fallback))(
        r, a, alive
    )


@functools.partial(jax.jit, static_argnames="actuator")
def _conn_batch(robot, r, v, sp, broken, actuator=True):
    return jax.vmap(
        lambda r_, v_, s_, b_: connect_lp_general(robot, r_, v_, s_, b_, actuator=actuator)
    )(r, v, sp, broken)


# Single samples, jitted (each compiles once per cable count).
_dist_one = jax.jit(distribute_exact)
_conn_one = jax.jit(connect_lp_general, static_argnames="actuator")


# ---------------------------------------------------------------- NumPy / HiGHS references


def _np_robot(robot):
    fields = ("anchors", "mass", "gravity", *PER_CABLE_FIELDS)
    return {f: np.asarray(getattr(robot, f), float) for f in fields}


def _units(rb, r):
    vec = rb["anchors"] - np.asarray(r, float)
    length = np.linalg.norm(vec, axis=1)
    return vec / length[:, None], length


def qp_highs(rb, r, a, alive):
    """``(feasible, tau (m,), misfit)``: the distribution QP by HiGHS, polished (module doc)."""
    import highspy
    from scipy.optimize import lsq_linear

    live = np.flatnonzero(alive > 0)
    u, _ = _units(rb, r)
    s = u[live].T  # (3, k)
    w = float(rb["mass"]) * (np.asarray(a, float) - rb["gravity"])
    lo, hi = rb["tau_min"][live], rb["tau_max"][live]
    mid = 0.5 * (lo + hi)
    k = len(live)
    tau = np.zeros(len(alive))
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("primal_feasibility_tolerance", 1e-10)
    h.setOptionValue("dual_feasibility_tolerance", 1e-10)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = k, 3
    lp.col_cost_ = -mid
    lp.col_lower_, lp.col_upper_ = lo, hi
    lp.row_lower_ = lp.row_upper_ = w
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.arange(0, 3 * k + 1, 3, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(np.arange(3, dtype=np.int32), k)
    lp.a_matrix_.value_ = s.T.reshape(-1)
    model = highspy.HighsModel()
    model.lp_ = lp
    model.hessian_.dim_ = k
    model.hessian_.format_ = highspy.HessianFormat.kTriangular
    model.hessian_.start_ = np.arange(k + 1, dtype=np.int32)
    model.hessian_.index_ = np.arange(k, dtype=np.int32)
    model.hessian_.value_ = np.ones(k)
    h.passModel(model)
    h.run()
    if h.getModelStatus() == highspy.HighsModelStatus.kInfeasible:
        fit = lsq_linear(s, w, bounds=(lo, hi), method="bvls", tol=1e-14)
        tau[live] = fit.x
        return False, tau, float(np.linalg.norm(s @ fit.x - w))
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    x = np.asarray(h.getSolution().col_value)
    # Polish on HiGHS's active set: x_F = mid_F + S_F^T lam, S_F x_F = w - S_B x_B.
    scale = float(np.max(hi))
    at_lo, at_hi = x <= lo + 1e-7 * scale, x >= hi - 1e-7 * scale
    free = ~(at_lo | at_hi)
    xb = np.where(at_lo, lo, hi)
    sf = s[:, free]
    try:
        lam = np.linalg.solve(sf @ sf.T, w - s[:, ~free] @ xb[~free] - sf @ mid[free])
    except np.linalg.LinAlgError:
        lam = None
    if lam is not None:
        z = mid + s.T @ lam
        y = np.where(free, z, xb)
        tol = KKT_TOL * scale
        kkt = (
            np.all(y >= lo - tol)
            and np.all(y <= hi + tol)
            and np.all(z[at_lo] <= lo[at_lo] + tol)  # multiplier signs of the active bounds
            and np.all(z[at_hi] >= hi[at_hi] - tol)
            and np.linalg.norm(s @ y - w) <= tol
        )
        if kkt:
            x = y
    tau[live] = x
    return True, tau, 0.0


def frame_np(r, v, sp):
    d = sp - r
    d = d / np.linalg.norm(d)
    vp = v - (v @ d) * d
    y = vp / np.linalg.norm(vp)  # random velocities: never along d
    return d, y, np.cross(d, y)


def torque_rows_np(rb, r, v):
    """Eq. 7 with ``r'' = f/m`` and ``f = S tau + m g``: ``c = c0 + C tau`` (``l' = -u.v``,
    ``l'' = -u.r'' - u'.v``, ``u'.v = -(|v|^2 - (u.v)^2)/l``), and the bounds at the motors'
    speeds ``-u.v/rho``: ``(c0, C, c_lo, c_hi)``."""
    u, length = _units(rb, r)
    mass = float(rb["mass"])
    k = rb["jm"] / rb["rho"]
    uv = u @ v
    big_c = -(k / mass)[:, None] * (u @ u.T) - np.diag(rb["rho"])
    c0 = -k * (u @ rb["gravity"]) + k * (v @ v - uv**2) / length - rb["b"] / rb["rho"] * uv
    c_lo, c_hi = torque_bounds_np(
        rb["c_min"], rb["c_max"], rb["omega_0"], rb["p_max"], -uv / rb["rho"]
    )
    return c0, big_c, c_lo, c_hi


def connect_highs(rb, r, v, sp, broken, actuator):
    """``(feasible, objective -f'_y - TIE f'_x, force (3,))`` by ``linprog`` (module doc)."""
    from scipy.optimize import linprog

    r, v, sp = (np.asarray(x, float) for x in (r, v, sp))
    d, y, z = frame_np(r, v, sp)
    u, _ = _units(rb, r)
    s = u.T
    mg = float(rb["mass"]) * rb["gravity"]
    a_ub, b_ub = [-(d @ s)], [d @ mg]
    live = broken == 0
    if actuator:
        c0, big_c, c_lo, c_hi = torque_rows_np(rb, r, v)
        for i in np.flatnonzero(live):
            a_ub += [big_c[i], -big_c[i]]
            b_ub += [c_hi[i] - c0[i], c0[i] - c_lo[i]]
    bounds = [
        (float(rb["tau_min"][i]), float(rb["tau_max"][i])) if live[i] else (0.0, 0.0)
        for i in range(len(live))
    ]
    res = linprog(
        y @ s + TIE * (d @ s),
        A_ub=np.array(a_ub),
        b_ub=np.array(b_ub),
        A_eq=(z @ s)[None, :],
        b_eq=[-(z @ mg)],
        bounds=bounds,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.status == 2:
        return False, np.nan, np.full(3, np.nan)
    assert res.status == 0, res.message
    f = s @ res.x + mg
    return True, -(y @ f) - TIE * (d @ f), f


def connect_violation_np(rb, r, v, sp, broken, tau, actuator):
    """Largest violation of the connecting-path LP's constraints by ``tau`` [N] (torque rows
    divided by ``rho``: newtons of tension)."""
    r, v, sp = (np.asarray(x, float) for x in (r, v, sp))
    d, _, z = frame_np(r, v, sp)
    u, _ = _units(rb, r)
    f = u.T @ tau + float(rb["mass"]) * rb["gravity"]
    live = broken == 0
    viol = [abs(z @ f), -(d @ f)]
    viol += list(np.where(live, np.maximum(rb["tau_min"] - tau, tau - rb["tau_max"]), abs(tau)))
    if actuator:
        c0, big_c, c_lo, c_hi = torque_rows_np(rb, r, v)
        c = c0 + big_c @ tau
        viol += list(np.where(live, np.maximum(c_lo - c, c - c_hi) / rb["rho"], 0.0))
    return max(viol)


# ---------------------------------------------------------------- hand cases


def test_static_equilibrium_at_the_cube_centre():
    # All 8 cables, no acceleration, at the centre: u_i = (+-1, +-1, +-1)/sqrt(3), and the
    # solution is symmetric, tau = mid +- lam/sqrt(3) with lam = (0, 0, lam): the z-row of
    # S tau = -m g gives 8 lam / 3 = m g, so upper - lower = 2 lam/sqrt(3) = m g sqrt(3)/4.
    robot = cube_robot()
    r = jnp.array([1.0, 1.0, 1.0])
    out = _dist_one(robot, r, jnp.zeros(3), jnp.ones(8))
    tau = np.asarray(out.tau)
    assert bool(out.ok) and bool(out.feasible)
    np.testing.assert_allclose(tau[:4], tau[0], rtol=1e-13)  # lower corners (z = 0)
    np.testing.assert_allclose(tau[4:], tau[4], rtol=1e-13)  # upper corners
    mid = 0.5 * (5.0 + 80.0)
    # sum of upper z-components minus lower: 4 (t_up - t_lo) / sqrt(3) = m g.
    np.testing.assert_allclose(tau[4] - tau[0], 3.0 * 9.81 * np.sqrt(3.0) / 4, rtol=1e-13)
    np.testing.assert_allclose(0.5 * (tau[4] + tau[0]), mid, rtol=1e-13)


def test_pose_at_a_bound_and_a_known_infeasible_force():
    robot = cube_robot()
    r = jnp.array([1.0, 1.0, 1.0])
    alive = jnp.ones(8).at[0].set(0.0)
    # An acceleration that the cables cannot give at all (over 20 g): infeasible, the fit
    # leaves a shortfall, and every tension is within its bounds.
    a = jnp.array([0.0, 0.0, -250.0])
    out = _dist_one(robot, r, a, alive)
    assert not bool(out.feasible) and not bool(out.ok)
    rb = _np_robot(robot)
    feas, _, misfit = qp_highs(rb, np.asarray(r), np.asarray(a), np.asarray(alive))
    assert not feas
    np.testing.assert_allclose(float(out.shortfall), misfit, rtol=REL_TOL)
    tau = np.asarray(out.tau)
    assert tau[0] == 0.0 and np.all(tau[1:] >= 5.0) and np.all(tau[1:] <= 80.0)
    # The largest downward push: pulling the four lower cables at tau_max and the upper ones at
    # tau_min is a vertex of the box, so the feasible boundary force is exactly that.
    lower = np.asarray(jnp.zeros(8).at[1:4].set(80.0).at[4:].set(5.0))
    u, _ = _units(rb, np.asarray(r))
    w_edge = u.T @ lower
    out = _dist_one(robot, r, jnp.asarray(w_edge / 3.0) + robot.gravity, alive)
    assert bool(out.feasible) and bool(out.ok)
    np.testing.assert_allclose(np.asarray(out.tau), lower, atol=1e-9)


def test_on_an_anchor_is_infeasible_and_nan_free():
    robot = cube_robot()
    r = robot.anchors[1]  # a lower corner
    for alive in (jnp.ones(8), jnp.ones(8).at[0].set(0.0)):  # cable 1 live in both
        out = _dist_one(robot, r, jnp.zeros(3), alive)
        assert not bool(out.feasible) and not bool(out.ok)
        assert np.all(np.isfinite(np.asarray(out.tau))) and np.isfinite(float(out.shortfall))
        conn = _conn_one(robot, r, jnp.array([0.1, 0.2, 0.0]), jnp.ones(3), 1.0 - alive)
        assert not bool(conn.ok)
        assert np.all(np.asarray(conn.force) == 0) and np.all(np.asarray(conn.tau) == 0)
    # On a broken cable's anchor nothing is degenerate; at a corner every cable pulls inwards
    # and tau_min > 0, so no distribution exists either (the slabs say so, not the anchor).
    out = _dist_one(robot, r, jnp.zeros(3), jnp.ones(8).at[1].set(0.0))
    assert not bool(out.feasible) and np.all(np.isfinite(np.asarray(out.tau)))
    assert float(out.shortfall) > 1.0


def test_too_few_live_cables_are_refused():
    robot = hexagon_robot()
    with pytest.raises(InputError, match="at least 3"):
        distribute_exact(robot, jnp.zeros(3), jnp.zeros(3), jnp.array([1, 1, 0, 0, 0, 0.0]))
    with pytest.raises(InputError, match="at least 3"):
        connect_lp_general(
            robot, jnp.zeros(3), jnp.zeros(3), jnp.ones(3), jnp.array([1, 1, 1, 1, 0, 0])
        )


# ---------------------------------------------------------------- against HiGHS


def _states(name, k, seed):
    """Per robot: ``(robot, r_dist, a, r_conn, v, sp, broken)`` for ``N_STATES // N_ROBOTS``
    states. The distribution's positions come from the middle 60 % of the layout's box (with
    accelerations of ~3 m/s^2 about 40 % of the states are feasible), the connecting path's
    from the whole box (~10-25 % infeasible)."""
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(x, float) for x in LAYOUT_BOXES[name])
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    out = []
    for _ in range(N_ROBOTS):
        robot = random_robot(LAYOUTS[name], rng)
        n = N_STATES // N_ROBOTS
        r_dist = rng.uniform(centre - 0.6 * half, centre + 0.6 * half, size=(n, 3))
        a = rng.normal(size=(n, 3)) * 3.0
        r_conn = rng.uniform(lo, hi, size=(n, 3))
        v = rng.normal(size=(n, 3)) * 0.6
        sp = rng.uniform(lo, hi, size=(n, 3))
        out.append((robot, r_dist, a, r_conn, v, sp, random_masks(robot.n_cables, k, n, rng)))
    return out


@pytest.mark.parametrize(("name", "k"), CASES, ids=IDS)
def test_distribution_matches_highs(name, k):
    feasible = []
    for robot, r, a, _, _, _, broken in _states(name, k, seed=17 + CASES.index((name, k))):
        alive = 1.0 - broken
        out = _dist_batch(robot, r, a, alive)
        rb = _np_robot(robot)
        scale = float(np.max(rb["tau_max"]))
        for i in range(len(r)):
            feas, tau, misfit = qp_highs(rb, r[i], a[i], alive[i])
            assert bool(out.feasible[i]) == feas, (i, feas)
            assert bool(out.ok[i]) == feas
            if feas:
                np.testing.assert_allclose(out.tau[i], tau, atol=REL_TOL * scale, rtol=0)
                assert float(out.shortfall[i]) <= REL_TOL * scale
            else:
                np.testing.assert_allclose(
                    float(out.shortfall[i]), misfit, atol=REL_TOL * scale, rtol=0
                )
                np.testing.assert_allclose(out.tau[i], tau, atol=1e-6 * scale, rtol=0)
            live = alive[i] > 0
            t = np.asarray(out.tau[i])
            assert np.all(t[~live] == 0)
            assert np.all(t[live] >= rb["tau_min"][live] - 1e-12 * scale)
            assert np.all(t[live] <= rb["tau_max"][live] + 1e-12 * scale)
            feasible.append(feas)
    assert 0.05 < np.mean(feasible) < 0.95, np.mean(feasible)


@pytest.mark.parametrize(("name", "k", "actuator"), CONNECT_CASES, ids=CONNECT_IDS)
def test_connect_lp_matches_highs(name, k, actuator):
    feasible = []
    seed = 31 + 2 * CASES.index((name, k)) + actuator
    states = _states(name, k, seed)
    if not actuator:
        states = states[:2]  # the torque rows are the hard part; fewer cases without them
    for robot, _, _, r, v, sp, broken in states:
        out = _conn_batch(robot, r, v, sp, broken, actuator=actuator)
        rb = _np_robot(robot)
        scale = float(np.max(rb["tau_max"]))
        for i in range(len(r)):
            feas, obj, f_ref = connect_highs(rb, r[i], v[i], sp[i], broken[i], actuator)
            assert bool(out.ok[i]) == feas, (i, feas)
            feasible.append(feas)
            if not feas:
                assert np.all(np.asarray(out.force[i]) == 0)
                assert np.all(np.asarray(out.tau[i]) == 0)
                continue
            d, y, _ = frame_np(r[i], v[i], sp[i])
            f = np.asarray(out.force[i])
            ours = -(y @ f) - TIE * (d @ f)
            assert abs(ours - obj) <= REL_TOL * scale, (ours, obj)
            np.testing.assert_allclose(f, f_ref, atol=REL_TOL * scale, rtol=0)
            viol = connect_violation_np(
                rb, r[i], v[i], sp[i], broken[i], np.asarray(out.tau[i]), actuator
            )
            assert viol <= REL_TOL * scale, viol
    assert 0.05 < np.mean(feasible) <= 1.0, np.mean(feasible)
    if actuator:
        assert np.mean(feasible) < 0.95, np.mean(feasible)


# ---------------------------------------------------------------- the 3-live functions

# The existing kernels, batched; the live set is an argument (one program for every cable).
_paper_distribute = jax.jit(jax.vmap(_distribute, in_axes=(None, 0, 0, None)))
_paper_connect = jax.jit(jax.vmap(connect_lp, in_axes=(None, 0, 0, None, None)))


def test_three_live_agree_with_the_paper_functions():
    robot = jc.paper_robot()
    rng = np.random.default_rng(5)
    n = N_STATES // N_ROBOTS
    r = rng.uniform(*LAYOUT_BOXES["paper"], size=(n, 3))
    a = rng.normal(size=(n, 3)) * 3.0
    v = rng.normal(size=(n, 3)) * 0.5
    sp = np.array([0.55, 0.6, 0.3])
    for broken in range(4):
        alive = (np.arange(4) != broken).astype(float)
        # fallback=False: infeasible forces get the clipped minimum-norm distribution, as in
        # the rollout today (the least-squares fallback is checked on 6 and 8 cables above).
        out = _dist_batch(robot, r, a, np.tile(alive, (n, 1)), fallback=False)
        raw, clipped, short, _ = _paper_distribute(robot, r, a, jnp.asarray(alive))
        raw = np.asarray(raw)
        lo, hi = np.asarray(robot.tau_min) * alive, np.asarray(robot.tau_max) * alive
        inside = np.all((raw >= lo) & (raw <= hi), axis=1)
        assert 0.1 < inside.mean() < 0.9
        np.testing.assert_array_equal(np.asarray(out.feasible), inside)
        np.testing.assert_allclose(np.asarray(out.tau)[inside], raw[inside], atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.asarray(out.tau), np.asarray(clipped), atol=1e-10, rtol=0)
        np.testing.assert_allclose(np.asarray(out.shortfall), np.asarray(short), atol=1e-10)

        mask = np.tile(1.0 - alive, (n, 1))
        ours = _conn_batch(robot, r, v, np.tile(sp, (n, 1)), mask)
        ref = _paper_connect(robot, r, v, jnp.asarray(sp), broken)
        np.testing.assert_array_equal(np.asarray(ours.ok), np.asarray(ref.ok))
        np.testing.assert_allclose(np.asarray(ours.force), np.asarray(ref.force), atol=1e-10)
        np.testing.assert_allclose(np.asarray(ours.tau), np.asarray(ref.tau), atol=1e-10)


# ---------------------------------------------------------------- transforms


def _fd(f, x, h):
    x = np.asarray(x, float)
    out = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        out.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(out, axis=-1)


def test_gradients_match_central_differences():
    robot = cube_robot(tau_min=20.0, tau_max=50.0)
    weights = jnp.linspace(0.5, 1.5, 8)
    alive = jnp.ones(8).at[2].set(0.0).at[5].set(0.0)
    r = jnp.array([0.7, 1.2, 0.9])

    def f(x, tm, dist=distribute_exact):
        return jnp.sum(weights * dist(robot.replace(tau_max=tm), x[:3], x[3:], alive).tau)

    grad_f = jax.jit(jax.grad(f, argnums=(0, 1)))
    # A feasible state with a cable at its upper bound (away from an active-set change), and
    # an infeasible one (the least-squares fallback, two cables inside their bounds).
    for a, feas, n_free in [([2.0, -3.0, 6.0], True, 5), ([5.0, -6.0, 10.0], False, 2)]:
        x = jnp.concatenate([r, jnp.asarray(a)])
        out = _dist_one(robot, r, x[3:], alive)
        assert bool(out.feasible) == feas
        t = np.asarray(out.tau)[np.asarray(alive) > 0]
        inside = (t > 20.0 + 1e-9) & (t < 50.0 - 1e-9)
        assert np.sum(inside) == n_free
        g_x, g_t = grad_f(x, jnp.asarray(50.0))
        assert np.all(np.asarray(g_x) != 0) and float(g_t) != 0
        for h in (1e-5, 1e-6):
            fd_x = _fd(lambda xx: float(f(jnp.asarray(xx), 50.0, _dist_one)), x, h)
            fd_t = _fd(lambda tt, x=x: float(f(x, jnp.asarray(tt), _dist_one)), np.array(50.0), h)
            np.testing.assert_allclose(np.asarray(g_x), fd_x, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(float(g_t), float(fd_t[0]), rtol=1e-6, atol=1e-6)

    # The connecting path: the Jacobian of force and tensions w.r.t. position and velocity, in
    # forward mode (its program compiles in ~60 % of the reverse-mode one's time here; reverse
    # mode goes through the same implicit step).
    robot = cube_robot()
    broken = jnp.array([0, 0, 1, 0, 0, 0, 0, 0])
    sp = jnp.array([1.0, 1.0, 0.8])

    def g(x, conn=connect_lp_general):
        c = conn(robot, x[:3], x[3:], sp, broken)
        return jnp.concatenate([c.force, c.tau])

    x = jnp.array([0.5, 0.3, 0.8, 0.2, 0.4, -0.1])
    assert bool(_conn_one(robot, x[:3], x[3:], sp, broken).ok)
    jac = np.asarray(jax.jit(jax.jacfwd(g))(x))
    assert np.all(np.isfinite(jac)) and np.any(jac[:3] != 0)
    for h in (1e-5, 1e-6):
        fd = _fd(lambda xx: np.asarray(g(jnp.asarray(xx), _conn_one)), x, h)
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)


def test_vmap_equals_loop_and_jit():
    robot = cube_robot()
    rng = np.random.default_rng(3)
    n = N_STATES // N_ROBOTS  # the batch size of the HiGHS tests: their programs are reused
    r = rng.uniform(*LAYOUT_BOXES["cube8"], size=(n, 3))
    a = rng.normal(size=(n, 3)) * 3.0
    v = rng.normal(size=(n, 3)) * 0.6
    sp = np.tile([1.0, 1.0, 0.8], (n, 1))
    broken = random_masks(8, 2, n, rng)
    dist = _dist_batch(robot, r, a, 1.0 - broken)
    conn = _conn_batch(robot, r, v, sp, broken)
    assert isinstance(dist, Distribution)
    assert 0 < np.mean(dist.feasible) < 1 and 0 < np.mean(conn.ok) < 1
    for i in range(n):
        d1 = _dist_one(robot, r[i], a[i], 1.0 - broken[i])
        c1 = _conn_one(robot, r[i], v[i], sp[i], broken[i])
        for x, y in [*zip(d1, dist, strict=True), *zip(c1, conn, strict=True)]:
            np.testing.assert_allclose(
                np.asarray(x, float), np.asarray(y[i], float), rtol=1e-12, atol=1e-12
            )


def test_float32_runs_and_is_close():
    robot64 = cube_robot()
    robot32 = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), robot64)
    rng = np.random.default_rng(8)
    n = N_STATES // N_ROBOTS  # the f64 programs of the HiGHS tests are reused
    r = rng.uniform(*LAYOUT_BOXES["cube8"], size=(n, 3))
    a = rng.normal(size=(n, 3)) * 4.0
    v = rng.normal(size=(n, 3)) * 0.6
    sp = np.tile([1.0, 1.0, 0.8], (n, 1))
    broken = random_masks(8, 1, n, rng)
    f32 = [np.asarray(x, np.float32) for x in (r, a, v, sp, broken)]
    d64 = _dist_batch(robot64, r, a, 1.0 - broken)
    d32 = _dist_batch(robot32, f32[0], f32[1], 1.0 - f32[4])
    assert d32.tau.dtype == jnp.float32
    # Feasibility may differ within float32 rounding of the boundary; compare where it agrees.
    same = np.asarray(d64.feasible) == np.asarray(d32.feasible)
    assert same.mean() > 0.97
    both = same & np.asarray(d64.feasible)
    assert 0.2 < both.mean() < 0.9 and np.all(np.asarray(d32.ok)[both])
    np.testing.assert_allclose(d32.tau[both], d64.tau[both], atol=F32_TOL * 80.0)
    neither = same & ~np.asarray(d64.feasible)
    np.testing.assert_allclose(
        d32.shortfall[neither], d64.shortfall[neither], atol=F32_TOL * 80.0, rtol=F32_TOL
    )
    c64 = _conn_batch(robot64, r, v, sp, broken)
    c32 = _conn_batch(robot32, f32[0], f32[2], f32[3], f32[4])
    assert c32.force.dtype == jnp.float32
    same = np.asarray(c64.ok) == np.asarray(c32.ok)
    assert same.mean() > 0.97
    both = same & np.asarray(c64.ok)
    assert both.mean() > 0.5
    # (The force is unique; with 7 live cables the tensions giving it need not be.)
    np.testing.assert_allclose(c32.force[both], c64.force[both], atol=F32_TOL * 80.0)
