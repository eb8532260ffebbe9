"""Kinematics (eqs. 1, 3, 6, 7, 12-17, 28) and direct kinematics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import cube_robot, hexagon_robot

import jaxcable as jc
from jaxcable import kinematics as kin

# Central differences in float64 with h = 1e-6 have truncation + rounding error ~1e-9.
FD_TOL = 1e-7


def _fd(f, x, h=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


R = np.array([1.3, 0.7, 0.2])
V = np.array([-0.5, 0.4, 0.1])
A = np.array([0.3, -1.0, 2.0])


def test_structure_matrix_columns_point_to_anchors(paper):
    s = kin.structure_matrix(paper.anchors, R)
    assert s.shape == (3, 4)
    np.testing.assert_allclose(jnp.linalg.norm(s, axis=0), 1.0)
    l = kin.cable_lengths(paper.anchors, R)
    np.testing.assert_allclose(R[None, :] + (s * l[None, :]).T, paper.anchors, atol=1e-14)
    w = kin.wrench_matrix(paper, R)
    np.testing.assert_allclose(w[:, 4], [0, 0, -3 * 9.81])


def test_length_rate_and_acceleration_match_finite_differences(paper):
    # l(t) along r(t) = R + V t + A t^2 / 2:  l' and l'' at t = 0.
    def lengths_at(t):
        t = float(np.asarray(t).reshape(()))
        return kin.cable_lengths(paper.anchors, R + V * t + 0.5 * A * t * t)

    ld = _fd(lengths_at, np.array([0.0]))[:, 0]
    np.testing.assert_allclose(kin.length_rates(paper.anchors, R, V), ld, atol=FD_TOL)
    ldd = (lengths_at(1e-4) - 2 * lengths_at(0.0) + lengths_at(-1e-4)) / 1e-8
    np.testing.assert_allclose(kin.length_accelerations(paper.anchors, R, V, A), ldd, atol=1e-5)


def test_structure_matrix_rate_matches_finite_differences(paper):
    sdot = _fd(lambda t: kin.structure_matrix(paper.anchors, R + V * t[0]), np.array([0.0]))
    np.testing.assert_allclose(
        kin.structure_matrix_rate(paper.anchors, R, V), sdot[..., 0], atol=FD_TOL
    )


def test_torque_map_is_eq7_with_eq15(paper):
    rob = paper.replace(rho=[0.03, 0.04, 0.05, 0.035], jm=[1e-4, 5e-4, 8e-4, 2e-4])
    tau = np.array([12.0, 20.0, 7.0, 30.0])
    s = kin.structure_matrix(rob.anchors, R)
    rdd = (s @ tau + rob.mass * rob.gravity) / rob.mass  # eq. 15
    c7 = kin.motor_torques(rob, R, V, rdd, tau)
    c0, big_c = kin.torque_map(rob, R, V)
    np.testing.assert_allclose(c0 + big_c @ tau, c7, rtol=1e-12, atol=1e-12)


def test_static_pulling_motor_has_negative_torque(paper):
    tau = np.full(4, 10.0)
    c = kin.motor_torques(paper, R, np.zeros(3), np.zeros(3), tau)
    np.testing.assert_allclose(c, -paper.rho * tau)


def test_angles_lengths_roundtrip(paper):
    l0 = np.array([1.0, 1.2, 0.9, 1.1])
    theta = np.array([3.0, -2.0, 0.5, 10.0])
    l = kin.lengths_from_angles(l0, paper.rho, theta)
    np.testing.assert_allclose(kin.angles_from_lengths(l0, paper.rho, l), theta)


@pytest.mark.parametrize("make", [jc.paper_robot, hexagon_robot, cube_robot])
def test_direct_kinematics_recovers_random_positions(make):
    rob = make()
    rng = np.random.default_rng(0)
    lo = rob.anchors.min(axis=0) + 0.1
    hi = rob.anchors.max(axis=0) - 0.1
    if np.ptp(np.asarray(rob.anchors[:, 2])) == 0:  # suspended: below the anchor plane
        lo = lo.at[2].set(-1.0)
        hi = hi.at[2].set(float(rob.anchors[0, 2]) - 0.05)
    pts = rng.uniform(lo, hi, size=(200, 3))
    lengths = jax.vmap(lambda r: kin.cable_lengths(rob.anchors, r))(pts)
    est = jax.jit(jax.vmap(lambda l: kin.direct_kinematics(rob.anchors, l)))(lengths)
    np.testing.assert_allclose(est, pts, atol=1e-9)


def test_direct_kinematics_with_three_taut_cables_picks_the_lower_solution(paper):
    rng = np.random.default_rng(1)
    pts = rng.uniform([0.1, 0.1, -0.8], [2.3, 1.5, 0.95], size=(200, 3))
    taut = jnp.array([1.0, 1.0, 0.0, 1.0])  # cable 3 broken (slack): three taut cables
    lengths = jax.vmap(lambda r: kin.cable_lengths(paper.anchors, r))(pts)
    # The slack cable's "length" is garbage: it must not matter.
    lengths = lengths.at[:, 2].set(123.0)
    est = jax.vmap(lambda l: kin.direct_kinematics(paper.anchors, l, taut))(lengths)
    np.testing.assert_allclose(est, pts, atol=1e-9)


def test_direct_kinematics_is_differentiable(paper):
    l = kin.cable_lengths(paper.anchors, R)
    jac = jax.jacobian(lambda l: kin.direct_kinematics(paper.anchors, l))(l)
    # Inverse relation: d r / d l times d l / d r = I.
    dl_dr = jax.jacobian(lambda r: kin.cable_lengths(paper.anchors, r))(jnp.asarray(R))
    np.testing.assert_allclose(jac @ dl_dr, np.eye(3), atol=1e-8)
