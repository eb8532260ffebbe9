"""Gradients of the limits against central finite differences (float64), away from kinks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from layouts import cube_robot

import jaxcable as jc

SP = jnp.array([0.55, 0.6, 0.3])
# (robot maker, broken, r, v): feasible samples with 3, 4 and 8 live cables.
POINTS = {
    "3live": (jc.paper_robot, 2, [1.85, 0.55, 0.4], [-0.5, 0.4, 0.0]),
    "4live": (jc.paper_robot, None, [1.6, 0.5, 0.35], [-0.4, 0.3, 0.1]),
    "8live": (cube_robot, None, [1.2, 0.9, 0.7], [0.3, -0.2, 0.4]),
}
H = 1e-6
# Central differences at h = 1e-6 on O(10) m/s^2 values: error ~ h^2 f''' + eps f / h ~ 1e-8.
FD_RTOL = 1e-6


def _fd_grad(f, x):
    x = np.asarray(x, float)
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = H
        g.flat[i] = (float(f(x + e)) - float(f(x - e))) / (2 * H)
    return g


def _smooth_here(f, x):
    """A kink within the FD stencil shows as disagreement between steps h and 2h."""
    x = np.asarray(x, float)
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = H
        g1 = (float(f(x + e)) - float(f(x - e))) / (2 * H)
        g2 = (float(f(x + 2 * e)) - float(f(x - 2 * e))) / (4 * H)
        if abs(g1 - g2) > 1e-6 * (1 + abs(g1)):
            return False
    return True


def _limit(make, broken, which, actuator=True):
    def f(robot, r, d, v):
        lim = jc.accel_limits(robot, r, d, v, broken=broken, actuator=actuator)
        return getattr(lim, which)

    return f


@pytest.mark.parametrize("which", ["a_min", "a_max"])
@pytest.mark.parametrize("point", list(POINTS))
@pytest.mark.parametrize("arg", ["r", "d", "v"])
def test_grad_wrt_state_matches_fd(point, which, arg):
    make, broken, r, v = POINTS[point]
    robot = make()
    r, v = jnp.array(r), jnp.array(v)
    d = SP - r
    args = dict(r=r, d=d, v=v)
    f = _limit(make, broken, which)

    def g(x):
        return f(robot, **{**args, arg: jnp.asarray(x)})

    assert bool(jc.accel_limits(robot, r, d, v, broken=broken).feasible)
    assert _smooth_here(g, args[arg]), "test point sits on an active-set change"
    np.testing.assert_allclose(
        jax.grad(g)(args[arg]), _fd_grad(g, args[arg]), rtol=FD_RTOL, atol=1e-6
    )


ROBOT_FIELDS = [f.name for f in dataclasses.fields(jc.CableRobot)]


@pytest.mark.parametrize("which", ["a_min", "a_max"])
@pytest.mark.parametrize("point", list(POINTS))
def test_grad_wrt_every_robot_parameter_matches_fd(point, which):
    make, broken, r, v = POINTS[point]
    robot = make()
    r, v = jnp.array(r), jnp.array(v)
    d = SP - r
    f = _limit(make, broken, which)
    grads = jax.grad(lambda rob: f(rob, r, d, v))(robot)
    nonzero = 0
    for name in ROBOT_FIELDS:
        x0 = getattr(robot, name)

        def g(x, name=name):
            return f(dataclasses.replace(robot, **{name: jnp.asarray(x)}), r, d, v)

        assert _smooth_here(g, x0), f"{name}: on an active-set change"
        got = np.asarray(getattr(grads, name))
        np.testing.assert_allclose(got, _fd_grad(g, x0), rtol=FD_RTOL, atol=1e-6, err_msg=name)
        nonzero += np.any(got != 0)
    # Anchors, mass, gravity and at least one bound always matter.
    assert nonzero >= 4


def test_check_grads_on_paper_case():
    robot = jc.paper_robot()
    r = jnp.array([1.85, 0.55, 0.4])
    v = jnp.array([-0.5, 0.4, 0.0])

    def f(r, v, rho):
        lim = jc.accel_limits(robot.replace(rho=rho), r, SP - r, v, broken=2)
        return jnp.stack([lim.a_min, lim.a_max])

    check_grads(f, (r, v, jnp.asarray(0.04)), order=1, modes=["rev", "fwd"], eps=1e-6)


def test_grad_through_paper_robot_factory():
    r = jnp.array([1.85, 0.55, 0.4])
    v = jnp.array([-0.5, 0.4, 0.0])

    def f(c_min):
        return jc.accel_limits(jc.paper_robot(c_min=c_min), r, SP - r, v, broken=2).a_min

    g = jax.grad(f)(-2.0)
    assert np.isfinite(g)
    np.testing.assert_allclose(g, _fd_grad(f, np.array(-2.0)), rtol=FD_RTOL, atol=1e-6)
