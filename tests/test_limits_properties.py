"""Property tests (hypothesis): generated poses, directions, speeds and robot parameters.

Complements the seeded random comparison with HiGHS: hypothesis searches for, and shrinks,
counterexamples near bounds that uniform sampling rarely hits.
"""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxcable as jc
from jaxcable.reference import limits_linprog

coord = st.floats(-0.5, 2.9, allow_nan=False)
height = st.floats(-0.8, 0.99, allow_nan=False)
comp = st.floats(-2.0, 2.0, allow_nan=False)
vec = st.tuples(comp, comp, comp)

# Looser than tests/test_limits_highs.py (1e-9): hypothesis seeks degenerate poses, where
# HiGHS's own optimum is off by more. Found case (2026-12-21): r = (0, 1e-9, 0), d = (1, 1, 0),
# intact, no actuator rows, tau_max = 20 N: HiGHS's a_min is 6.4e-9 from the exact optimum,
# ours 1e-15 (test_a_degenerate_case_is_the_exact_rational_optimum below).
REL_TOL = 1e-8


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    x=coord,
    y=coord,
    z=height,
    d=vec,
    v=vec,
    broken=st.sampled_from([None, 0, 1, 2, 3]),
    actuator=st.booleans(),
    rho=st.floats(0.02, 0.05),
    c_min=st.floats(-3.0, -0.8),
    tau_max=st.floats(20.0, 80.0),
)
def test_limits_equal_highs_on_generated_cases(
    x, y, z, d, v, broken, actuator, rho, c_min, tau_max
):
    d = np.asarray(d)
    if np.linalg.norm(d) < 1e-3:
        d = np.array([1.0, 0.0, 0.0])
    robot = jc.paper_robot(rho=rho, c_min=c_min, tau_max=tau_max)
    r = np.array([x, y, z])
    lim = jc.accel_limits(robot, r, d, np.asarray(v), broken=broken, actuator=actuator)
    lo, hi, ok = limits_linprog(robot, r, d, np.asarray(v), broken, actuator)
    assert bool(lim.feasible) == ok
    if ok:
        np.testing.assert_allclose([lim.a_min, lim.a_max], [lo, hi], rtol=REL_TOL, atol=REL_TOL)


@settings(max_examples=100, deadline=None)
@given(x=coord, y=coord, z=height, d=vec, v=vec, broken=st.sampled_from([None, 2]))
def test_iterative_inside_exact_inside_torque_free(x, y, z, d, v, broken):
    d = np.asarray(d)
    if np.linalg.norm(d) < 1e-3:
        d = np.array([0.0, 1.0, 0.0])
    robot = jc.paper_robot()
    r = np.array([x, y, z])
    free = jc.accel_limits(robot, r, d, np.asarray(v), broken=broken, actuator=False)
    exact = jc.accel_limits(robot, r, d, np.asarray(v), broken=broken)
    it = jc.accel_limits(robot, r, d, np.asarray(v), broken=broken, method="iterative")
    assert not (bool(it.feasible) and not bool(exact.feasible))
    assert not (bool(exact.feasible) and not bool(free.feasible))
    if bool(exact.feasible):
        assert free.a_min - 1e-12 <= exact.a_min <= exact.a_max <= free.a_max + 1e-12
    if bool(it.feasible):
        assert exact.a_min - 1e-9 <= it.a_min and it.a_max <= exact.a_max + 1e-9


def _exact_limits(a_eq, b_eq, lb, ub):
    """Min and max of the last variable (free) over ``a_eq x = b_eq`` with the box on the
    others, by every basis in exact rational arithmetic (3 equations; tensions at bounds)."""
    import itertools
    from fractions import Fraction as F

    def solve(m, y):
        n = len(m)
        m = [row[:] + [y[i]] for i, row in enumerate(m)]
        for c in range(n):
            p = next((i for i in range(c, n) if m[i][c] != 0), None)
            if p is None:
                return None
            m[c], m[p] = m[p], m[c]
            for i in range(n):
                if i != c and m[i][c] != 0:
                    f = m[i][c] / m[c][c]
                    m[i] = [a - f * b for a, b in zip(m[i], m[c], strict=True)]
        return [m[i][n] / m[i][i] for i in range(n)]

    k = a_eq.shape[1] - 1
    vals = []
    for fixed in itertools.combinations(range(k), k - 2):
        for bs in itertools.product((lb, ub), repeat=k - 2):
            free = [i for i in range(k) if i not in fixed] + [k]
            m = [[F(float(a_eq[i, j])) for j in free] for i in range(3)]
            y = [
                F(float(b_eq[i]))
                - sum(F(float(a_eq[i, f])) * F(float(b[f])) for f, b in zip(fixed, bs, strict=True))
                for i in range(3)
            ]
            x = solve(m, y)
            if x is not None and all(
                F(float(lb[j])) <= x[n] <= F(float(ub[j])) for n, j in enumerate(free[:-1])
            ):
                vals.append(x[-1])
    return float(min(vals)), float(max(vals))


def test_a_degenerate_case_is_the_exact_rational_optimum():
    """The case hypothesis found where HiGHS and the engine differ by 6.4e-9: the engine's
    limits are the exact optimum of the same float64 LP data (rational arithmetic) to 1e-14."""
    from jaxcable.reference import lp_data

    robot = jc.paper_robot(rho=0.03125, c_min=-1.0, tau_max=20.0)
    r, d, v = np.array([0.0, 1e-9, 0.0]), np.array([1.0, 1.0, 0.0]), np.zeros(3)
    lim = jc.accel_limits(robot, r, d, v, actuator=False)
    a_eq, b_eq, _, _, lb, ub = lp_data(robot, r, d, v, None, False)
    lo, hi = _exact_limits(a_eq, b_eq, lb, ub)
    np.testing.assert_allclose([lim.a_min, lim.a_max], [lo, hi], rtol=1e-14, atol=1e-14)
    ref = limits_linprog(robot, r, d, v, None, False)
    assert abs(ref[0] - lo) > 1e-9  # HiGHS is the one off here
