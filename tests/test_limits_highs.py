"""Exactness: the limits equal the LP optimum of HiGHS on seeded random cases.

Per layout (3 and 4 live cables of the paper's robot, a 6-cable suspended and an 8-cable fully
constrained robot) and variant (with and without actuator dynamics, zero and non-zero
velocity): 1,000 cases over 10 robots with randomised parameters, infeasible ones included
(16,000 over the intact layouts, 1,600 with a cable broken, 3,200 with two: 20,800 in all).

HiGHS through ``highspy`` with one reused model per check (:func:`jaxcable.reference.
limits_highs`, 6-18x faster than ``scipy.optimize.linprog``'s wrapper), itself checked against
``linprog`` below.
"""

import numpy as np
import pytest
from layouts import LAYOUT_BOXES, cube_robot, hexagon_robot, random_robot

import jaxcable as jc
from jaxcable.reference import limits_highs, limits_linprog

N_CASES = 1000
N_ROBOTS = 10
# HiGHS solves to 1e-10 primal/dual feasibility here; the optimum of these small, well-scaled
# LPs is then accurate to ~1e-12, and the engine's closed forms to ~1e-13 (measured).
REL_TOL = 1e-9

LAYOUTS = {
    "paper-3live": (jc.paper_robot, "paper", 2),
    "paper-4live": (jc.paper_robot, "paper", None),
    "hex6": (hexagon_robot, "hex6", None),
    "cube8": (cube_robot, "cube8", None),
    # one broken cable of the larger robots (5 and 7 live cables), fewer cases
    "hex6-broken": (hexagon_robot, "hex6", 1),
    "cube8-broken": (cube_robot, "cube8", 3),
}


def random_cases(box, n, rng, moving):
    lo, hi = box
    r = rng.uniform(lo, hi, size=(n, 3))
    d = rng.normal(size=(n, 3))
    v = rng.normal(size=(n, 3)) if moving else np.zeros((n, 3))
    return r, d, v


def compare(robot, r, d, v, broken, actuator, method="exact"):
    lim = jc.accel_limits(robot, r, d, v, broken=broken, actuator=actuator, method=method)
    ours = [np.asarray(x) for x in lim]
    ref = limits_highs(robot, r, d, v, broken, actuator)
    feas = ref[:, 2].astype(bool)
    np.testing.assert_array_equal(ours[2], feas, err_msg="feasibility differs from HiGHS")
    for k in (0, 1):
        np.testing.assert_allclose(
            ours[k][feas],
            ref[feas, k],
            rtol=REL_TOL,
            atol=REL_TOL,
            err_msg=("a_min", "a_max")[k],
        )
        assert np.all(np.isnan(ours[k][~feas]))
    return feas


@pytest.mark.slow
@pytest.mark.parametrize("moving", [False, True], ids=["v0", "v"])
@pytest.mark.parametrize("actuator", [False, True], ids=["no-actuator", "actuator"])
@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_limits_match_highs(layout, actuator, moving):
    make, box, broken = LAYOUTS[layout]
    n = N_CASES if not layout.endswith("broken") else N_CASES // 5
    seed = [*LAYOUTS].index(layout) * 4 + 2 * actuator + moving  # stable across runs
    rng = np.random.default_rng(seed)
    feasible = []
    per = n // N_ROBOTS
    for _ in range(N_ROBOTS):
        robot = random_robot(make, rng)
        r, d, v = random_cases(LAYOUT_BOXES[box], per, rng, moving)
        feasible.append(compare(robot, r, d, v, broken, actuator))
    feasible = np.concatenate(feasible)
    # The random set must exercise both outcomes.
    assert 0.05 < feasible.mean() < 0.95, feasible.mean()


#: Several broken cables, as masks (issue 17): a random set of ``k`` per sample.
#: Cases per masked variant (over 4 robots).
N_MASKED = 400
MASKED = {"hex6-2broken": (hexagon_robot, "hex6", 2), "cube8-2broken": (cube_robot, "cube8", 2)}


def random_masks(m, k, n, rng):
    """``(n, m)`` boolean masks with ``k`` broken cables each (a random set per sample)."""
    out = np.zeros((n, m), bool)
    for row in out:
        row[rng.choice(m, k, replace=False)] = True
    return out


@pytest.mark.parametrize("moving", [False, True], ids=["v0", "v"])
@pytest.mark.parametrize("actuator", [False, True], ids=["no-actuator", "actuator"])
@pytest.mark.parametrize("layout", list(MASKED))
def test_limits_with_two_broken_cables_match_highs(layout, actuator, moving):
    make, box, k = MASKED[layout]
    seed = 100 + [*MASKED].index(layout) * 4 + 2 * actuator + moving
    rng = np.random.default_rng(seed)
    feasible, per = [], N_MASKED // 4
    for _ in range(4):
        robot = random_robot(make, rng)
        r, d, v = random_cases(LAYOUT_BOXES[box], per, rng, moving)
        broken = random_masks(robot.n_cables, k, per, rng)
        feasible.append(compare(robot, r, d, v, broken, actuator))
    feasible = np.concatenate(feasible)
    assert 0.05 < feasible.mean() < 0.95, feasible.mean()


def test_a_mask_of_one_broken_cable_equals_its_index():
    rng = np.random.default_rng(7)
    robot = random_robot(cube_robot, rng)
    r, d, v = random_cases(LAYOUT_BOXES["cube8"], 300, rng, True)
    by_index = jc.accel_limits(robot, r, d, v, broken=3)
    by_mask = jc.accel_limits(robot, r, d, v, broken=np.arange(8) == 3)
    np.testing.assert_array_equal(by_index.feasible, by_mask.feasible)
    assert 0.05 < float(np.mean(by_index.feasible)) < 0.95
    for a, b in ((by_index.a_min, by_mask.a_min), (by_index.a_max, by_mask.a_max)):
        np.testing.assert_allclose(b, a, rtol=1e-11, atol=1e-11)


def test_masks_leaving_too_few_cables_and_iterative_masks_are_refused():
    robot = cube_robot()
    r = np.full((1, 3), 1.0)
    d = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(jc.InputError, match="broken: 8 cables with 6 broken leave 2 live"):
        jc.accel_limits(robot, r, d, broken=np.arange(8) < 6)
    with pytest.raises(jc.InputError, match=r"needs shape \(\.\.\., 8\)"):
        jc.accel_limits(robot, r, d, broken=np.ones(4, bool))
    with pytest.raises(jc.InputError, match="iterative method takes one broken cable"):
        jc.accel_limits(robot, r, d, broken=np.arange(8) < 2, method="iterative")


@pytest.mark.parametrize("broken", [2, None], ids=["3live", "4live"])
def test_general_zonotope_solver_matches_highs_on_small_layouts(broken):
    # The general solver, forced where the specialised closed forms normally run.
    rng = np.random.default_rng(11)
    robot = random_robot(jc.paper_robot, rng)
    r, d, v = random_cases(LAYOUT_BOXES["paper"], 300, rng, moving=True)
    compare(robot, r, d, v, broken, True, method="zonotope")


#: The planning variants as data (jaxcable.limits.api.planning_limits): the layouts of every
#: exact solver (3 and 4 live cables, 5 live by the zonotope, a mask of two broken).
AS_DATA = {
    "paper-3live": (jc.paper_robot, "paper", 2),
    "paper-4live": (jc.paper_robot, "paper", None),
    "hex6-broken": (hexagon_robot, "hex6", 1),
    "cube8-2broken": (cube_robot, "cube8", np.arange(8) < 2),
}


@pytest.mark.parametrize("layout", list(AS_DATA))
def test_limits_with_the_variant_as_data_match_highs(layout):
    """One program for both variants: the torque rows selected by a traced flag (each replaced
    by a copy of a tension row where it is off) give HiGHS's optimum with and without them;
    the iterative method behind a traced flag gives the static method's limits."""
    import jax
    import jax.numpy as jnp

    from jaxcable.limits.api import limits_kernel, planning_limits

    make, box, broken = AS_DATA[layout]
    rng = np.random.default_rng(300 + [*AS_DATA].index(layout))
    robot = random_robot(make, rng)
    r, d, v = random_cases(LAYOUT_BOXES[box], 80, rng, True)
    b = None if broken is None else jnp.asarray(broken)

    masked = np.ndim(broken) == 1  # (the iterative method takes no mask: a static False)

    @jax.jit
    def as_data(actuator, iterative):
        def one(r_, d_, v_):
            it = False if masked else iterative
            return planning_limits(robot, r_, d_, v_, b, actuator=actuator, iterative=it)

        return jax.vmap(one)(r, d, v)

    for actuator in (False, True):
        lim = as_data(jnp.asarray(actuator), jnp.asarray(False))
        ref = limits_highs(robot, r, d, v, broken, actuator)
        feas = ref[:, 2].astype(bool)
        assert 0.05 < feas.mean() < 0.95, feas.mean()
        np.testing.assert_array_equal(np.asarray(lim.feasible), feas)
        for k in (0, 1):
            got = np.asarray(lim[k])
            np.testing.assert_allclose(got[feas], ref[feas, k], rtol=REL_TOL, atol=REL_TOL)
            assert np.all(np.isnan(got[~feas]))
    if broken is not None and not masked:  # the iterative method: one broken cable
        lim = as_data(jnp.asarray(True), jnp.asarray(True))
        ref = jax.vmap(lambda *x: limits_kernel(robot, *x, broken, method="iterative"))(r, d, v)
        np.testing.assert_array_equal(np.asarray(lim.feasible), np.asarray(ref.feasible))
        for got, want in zip(lim[:2], ref[:2], strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("actuator", [False, True], ids=["no-actuator", "actuator"])
def test_the_reused_highs_model_equals_linprog(actuator):
    """The reference of this module (one reused, warm-started ``highspy`` model) against a fresh
    ``scipy.optimize.linprog`` per LP: the same feasibility and optimum, infeasible cases and a
    change of the LP's shape (3, 4 and 3 live cables again) included."""
    rng = np.random.default_rng(21)
    robot = random_robot(jc.paper_robot, rng)
    r, d, v = random_cases(LAYOUT_BOXES["paper"], 120, rng, True)
    broken = np.tile([False] * 4, (120, 1))
    broken[:40, 2] = broken[80:, 1] = True  # 3 live, then 4, then 3 again
    got = limits_highs(robot, r, d, v, broken, actuator)
    want = np.array(
        [
            limits_linprog(robot, *x, broken[i], actuator)
            for i, x in enumerate(zip(r, d, v, strict=True))
        ]
    )
    feas = want[:, 2].astype(bool)
    assert 0.05 < feas.mean() < 0.95, feas.mean()
    np.testing.assert_array_equal(got[:, 2].astype(bool), feas)
    np.testing.assert_allclose(got[feas, :2], want[feas, :2], rtol=REL_TOL, atol=REL_TOL)
    assert np.all(np.isnan(got[~feas, :2]))
