"""Acceleration limits: named hand cases and bad input (eqs. 17, 20-22)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable import kinematics as kin

SP = np.array([0.55, 0.6, 0.3])
ZERO = np.zeros(3)


def _static_tensions(robot, r, live):
    s = np.asarray(kin.structure_matrix(robot.anchors, r))[:, live]
    return np.linalg.solve(s, -float(robot.mass) * np.asarray(robot.gravity))


@pytest.mark.parametrize("actuator", [False, True])
def test_static_equilibrium_feasible_iff_static_tensions_in_bounds(paper, actuator):
    # Three live cables: the static tensions are unique. a = 0 is within the limits exactly
    # where they lie in [tau_min, tau_max] (the torque -rho tau is then within [-2, 2] N m).
    rng = np.random.default_rng(3)
    pts = rng.uniform([0.0, 0.0, -0.5], [2.4, 1.6, 0.9], size=(300, 3))
    d = rng.normal(size=(300, 3))
    lim = jc.accel_limits(paper, pts, d, broken=2, actuator=actuator)
    zero_ok = np.asarray(lim.feasible & (lim.a_min <= 0) & (lim.a_max >= 0))
    tau = np.stack([_static_tensions(paper, r, [0, 1, 3]) for r in pts])
    in_bounds = np.all((tau >= 5.0) & (tau <= 50.0), axis=1)
    assert in_bounds.any() and (~in_bounds).any()
    np.testing.assert_array_equal(zero_ok, in_bounds)


def test_symmetric_pose_of_the_intact_robot(paper):
    # At the centre of the frame the robot is symmetric under x -> L1 - x (cables 1<->2, 3<->4):
    # the limits along +x and -x coincide, and a_min(d) = -a_max(-d) for any d.
    centre = np.array([1.2, 0.8, 0.3])
    ex = np.array([1.0, 0.0, 0.0])
    plus = jc.accel_limits(paper, centre, ex)
    minus = jc.accel_limits(paper, centre, -ex)
    np.testing.assert_allclose(plus.a_max, minus.a_max, rtol=1e-12)
    np.testing.assert_allclose(plus.a_min, -minus.a_max, rtol=1e-12)
    np.testing.assert_allclose(plus.a_max, -minus.a_min, rtol=1e-12)
    assert float(plus.a_min) < 0 < float(plus.a_max)


def test_pose_made_infeasible_by_the_broken_cable(paper):
    # Near anchor 3 (index 2), outside the triangle of the other anchors: with cable 3 broken no
    # tensions give a vertical force (any a along z); the intact robot can.
    r = np.array([2.2, 1.4, 0.3])
    up = np.array([0.0, 0.0, 1.0])
    broken = jc.accel_limits(paper, r, up, broken=2)
    assert not bool(broken.feasible)
    assert np.isnan(broken.a_min) and np.isnan(broken.a_max)
    assert bool(jc.accel_limits(paper, r, up).feasible)


@pytest.mark.parametrize("actuator", [False, True])
def test_an_active_bound_at_the_optimum(paper, actuator):
    # Three live cables: the tensions at a_max are tau(a) = S^-1 m (a d - g); at the optimum at
    # least one tension or torque row is active.
    r = np.array([1.85, 0.55, 0.4])
    v = np.array([-0.5, 0.4, 0.0])
    d = SP - r
    lim = jc.accel_limits(paper, r, d, v, broken=2, actuator=actuator)
    live = [0, 1, 3]
    s = np.asarray(kin.structure_matrix(paper.anchors, r))[:, live]
    dn = d / np.linalg.norm(d)
    for a in (float(lim.a_min), float(lim.a_max)):
        tau = np.linalg.solve(s, 3.0 * (a * dn - np.asarray(paper.gravity)))
        c = np.asarray(kin.motor_torques(paper, r, v, a * dn, np.insert(tau, 2, 0.0)))[live]
        slack = np.concatenate([tau - 5.0, 50.0 - tau])
        if actuator:
            slack = np.concatenate([slack, c + 2.0, 2.0 - c])
        assert slack.min() > -1e-9
        assert abs(slack.min()) < 1e-9


def test_torque_rows_only_shrink_the_interval(paper):
    rng = np.random.default_rng(4)
    r = rng.uniform([0, 0, -0.3], [2.4, 1.6, 0.9], size=(500, 3))
    d = rng.normal(size=(500, 3))
    v = rng.normal(size=(500, 3))
    for broken in (None, 2):
        no = jc.accel_limits(paper, r, d, v, broken=broken, actuator=False)
        yes = jc.accel_limits(paper, r, d, v, broken=broken, actuator=True)
        assert not np.any(yes.feasible & ~no.feasible)
        both = np.asarray(yes.feasible)
        assert np.all(yes.a_max[both] <= no.a_max[both] + 1e-12)
        assert np.all(yes.a_min[both] >= no.a_min[both] - 1e-12)


def test_direction_is_normalised(paper):
    r = np.array([1.0, 0.9, 0.2])
    d = np.array([0.3, -0.2, 0.1])
    a = jc.accel_limits(paper, r, d, broken=2)
    b = jc.accel_limits(paper, r, 7.5 * d, broken=2)
    np.testing.assert_allclose(a.a_max, b.a_max, rtol=1e-14)


def test_broken_cable_index_is_zero_based(paper):
    # Cable 3 of the paper is index 2: breaking it or breaking index 0 gives different results.
    r = np.array([1.85, 0.55, 0.3])
    d = SP - r
    three = jc.accel_limits(paper, r, d, broken=2)
    one = jc.accel_limits(paper, r, d, broken=0)
    assert float(three.a_max) != pytest.approx(float(one.a_max))


# ---------------------------------------------------------------- bad input: value or error


def test_on_an_anchor_is_infeasible_nan(paper):
    lim = jc.accel_limits(paper, paper.anchors[0], np.array([1.0, 0.0, 0.0]), broken=2)
    assert not bool(lim.feasible) and np.isnan(lim.a_max)
    # On the broken cable's anchor the live cables are fine (no error, a value).
    lim = jc.accel_limits(paper, paper.anchors[2], np.array([-1.0, 0.0, 0.0]), broken=2)
    assert np.isfinite(lim.a_max) or not bool(lim.feasible)


def test_zero_direction_is_infeasible_nan(paper):
    lim = jc.accel_limits(paper, np.array([1.0, 0.8, 0.3]), ZERO)
    assert not bool(lim.feasible) and np.isnan(lim.a_min)


def test_gradients_at_bad_samples_are_nan_and_masking_works_in_forward_mode(paper):
    # On an anchor: infeasible. Its derivative is NaN, not a silent 0 (docs/design.md).
    def a_max(r):
        return jc.accel_limits(paper, r, np.array([1.0, 0.0, 0.0]), broken=2).a_max

    def masked(r):
        lim = jc.accel_limits(paper, r, np.array([1.0, 0.0, 0.0]), broken=2)
        return jnp.where(lim.feasible, lim.a_max, 0.0)

    bad, good = paper.anchors[0], jnp.array([1.0, 0.8, 0.3])
    assert np.all(np.isnan(jax.grad(a_max)(bad))) and np.all(np.isnan(jax.jacfwd(a_max)(bad)))
    assert np.all(np.isfinite(jax.grad(a_max)(good)))
    # Forward mode: a masked-out sample contributes 0. Reverse mode cannot tell a masked
    # sample from a used one (0 * NaN): it stays NaN (drop such samples by indexing instead).
    assert np.all(jax.jacfwd(masked)(bad) == 0.0)
    assert np.all(np.isnan(jax.grad(masked)(bad)))


def test_broken_out_of_range_is_a_clear_error(paper):
    r, d = np.array([1.0, 0.8, 0.3]), np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"broken: expected a 0-based cable index in \[0, 3\]"):
        jc.accel_limits(paper, r, d, broken=4)
    with pytest.raises(ValueError, match="broken"):
        jc.accel_limits(paper, r, d, broken=-1)
    with pytest.raises(ValueError, match="integer"):
        jc.accel_limits(paper, r, d, broken=2.0)


def test_traced_broken_out_of_range_is_nan(paper):
    r, d = jnp.array([1.0, 0.8, 0.3]), jnp.array([1.0, 0.0, 0.0])
    f = jax.jit(lambda b: jc.accel_limits(paper, r, d, broken=b))
    assert not bool(f(7).feasible) and np.isnan(f(7).a_max)
    assert bool(f(2).feasible)


def test_other_bad_arguments(paper):
    r, d = np.array([1.0, 0.8, 0.3]), np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"r: expected shape \(..., 3\)"):
        jc.accel_limits(paper, r[:2], d)
    with pytest.raises(ValueError, match="method"):
        jc.accel_limits(paper, r, d, method="admm")
    with pytest.raises(ValueError, match="common batch shape"):
        jc.accel_limits(paper, np.zeros((4, 3)) + r, np.zeros((5, 3)) + d)
    three = jc.paper_robot(anchors=paper.anchors[:3])
    with pytest.raises(ValueError, match="leave 2 live"):
        jc.accel_limits(three, r, d, broken=0)
    assert bool(jc.accel_limits(three, np.array([1.5, 0.4, 0.3]), d).feasible) in (True, False)


def test_batch_shapes_broadcast(paper):
    r = np.random.default_rng(5).uniform([0, 0, 0], [2.4, 1.6, 0.9], size=(4, 5, 3))
    lim = jc.accel_limits(paper, r, SP, broken=np.array([0, 1, 2, 3, 2])[None, :])
    assert lim.a_max.shape == (4, 5)
    one = jc.accel_limits(paper, r[1, 3], SP, broken=3)
    np.testing.assert_allclose(lim.a_max[1, 3], one.a_max, equal_nan=True)


def test_row_flat_on_paper_stays_flat_under_jit():
    # Found by hypothesis: at r = (0, 1.5, 0) with cable 1 broken and d = x, one tension does
    # not depend on a (slope exactly 0 on paper, ~1e-17 after FMA contraction under jit, with
    # XLA recomputing it with different signs in two fusions). HiGHS: [6.8273752, 7.9282645].
    robot = jc.paper_robot(rho=0.03125, c_min=-1.0, tau_max=21.0)
    r, d = np.array([0.0, 1.5, 0.0]), np.array([1.0, 0.0, 0.0])
    for method in ("exact", "zonotope"):
        lim = jc.accel_limits(robot, r, d, broken=0, actuator=False, method=method)
        np.testing.assert_allclose(
            [lim.a_min, lim.a_max], [6.8273752044721805, 7.92826451300234], rtol=1e-12
        )
