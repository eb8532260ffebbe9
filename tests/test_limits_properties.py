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

# Same tolerance as tests/test_limits_highs.py (HiGHS at 1e-10 feasibility tolerances).
REL_TOL = 1e-9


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
