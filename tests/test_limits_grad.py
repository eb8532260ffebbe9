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


def _both(broken, actuator=True):
    """``(robot, r, d, v) -> [a_min, a_max]``: both limits, so that one reverse-mode Jacobian
    (one compilation per point) gives every derivative of a test."""

    def f(robot, r, d, v):
        lim = jc.accel_limits(robot, r, d, v, broken=broken, actuator=actuator)
        return jnp.stack([lim.a_min, lim.a_max])

    return f


WHICH = ("a_min", "a_max")


@pytest.mark.parametrize("point", list(POINTS))
def test_grad_wrt_state_matches_fd(point):
    """Both limits w.r.t. the position, the direction and the velocity."""
    make, broken, r, v = POINTS[point]
    robot = make()
    r, v = jnp.array(r), jnp.array(v)
    args = dict(r=r, d=SP - r, v=v)
    f = _both(broken)
    assert bool(jc.accel_limits(robot, r, args["d"], v, broken=broken).feasible)
    jac = dict(zip(args, jax.jacrev(f, argnums=(1, 2, 3))(robot, *args.values()), strict=True))
    for arg, x0 in args.items():
        for k, which in enumerate(WHICH):

            def g(x, arg=arg, k=k):
                return f(robot, **{**args, arg: jnp.asarray(x)})[k]

            assert _smooth_here(g, x0), f"{which} d/d{arg}: the point is on an active-set change"
            np.testing.assert_allclose(
                jac[arg][k], _fd_grad(g, x0), rtol=FD_RTOL, atol=1e-6, err_msg=f"{which} {arg}"
            )


ROBOT_FIELDS = [f.name for f in dataclasses.fields(jc.CableRobot)]


@pytest.mark.parametrize("point", list(POINTS))
def test_grad_wrt_every_robot_parameter_matches_fd(point):
    make, broken, r, v = POINTS[point]
    robot = make()
    r, v = jnp.array(r), jnp.array(v)
    d = SP - r
    f = _both(broken)
    jac = jax.jacrev(lambda rob: f(rob, r, d, v))(robot)
    for k, which in enumerate(WHICH):
        nonzero = 0
        for name in ROBOT_FIELDS:
            x0 = getattr(robot, name)

            def g(x, name=name, k=k):
                return f(dataclasses.replace(robot, **{name: jnp.asarray(x)}), r, d, v)[k]

            assert _smooth_here(g, x0), f"{which} {name}: on an active-set change"
            got = np.asarray(getattr(jac, name))[k]
            np.testing.assert_allclose(
                got, _fd_grad(g, x0), rtol=FD_RTOL, atol=1e-6, err_msg=f"{which} {name}"
            )
            nonzero += np.any(got != 0)
        # Anchors, mass, gravity and at least one bound always matter.
        assert nonzero >= 4, which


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
