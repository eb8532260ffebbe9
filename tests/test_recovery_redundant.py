"""The recovery on robots with more than 4 cables (issue 17): an 8-cable cube frame with one
cable broken recovers through the same batch-native rollout (the exact tension distribution and
connecting-path LP of :mod:`jaxcable.recovery.redundant` in place of the 3-live ones)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import cube_robot

import jaxcable as jc
from jaxcable.errors import InputError
from jaxcable.recovery.validate import check_case

#: tau_max = 40 N: the tensions closest to the middle of [5, 40] N ask the paper's motors for
#: ~0.9 N m; with 80 N (the limit tests' cube) the middle asks ~1.7 N m and the line saturates.
ROBOT = cube_robot(tau_max=40.0)
SETTINGS = jc.recovery.Settings(duration=2.0)
#: Tension bound tolerance [N]: the plant's LCP tensions, not the commanded ones, are checked;
#: the stabilised constraint lets them pass a bound by rounding and one substep of feedback.
TENSION_TOL = 0.05


def _case(r, v, broken=0):
    return jc.FailureCase(
        r_fail=jnp.asarray(r, float),
        v_fail=jnp.asarray(v, float),
        t_fail=jnp.asarray(0.5),
        sp=jnp.array([1.0, 1.0, 1.0]),
        broken=jnp.asarray(broken),
    )


CASES = [
    _case([1.3, 1.0, 1.1], [0.3, -0.2, 0.1], 0),
    _case([0.7, 1.2, 0.9], [-0.2, 0.3, -0.1], 5),
]


@pytest.fixture(scope="module")
def single():
    return [jax.device_get(jc.simulate(ROBOT, c, SETTINGS)) for c in CASES]


def test_an_eight_cable_robot_recovers_within_its_limits(single):
    for case, (traj, s) in zip(CASES, single, strict=True):
        check_case(ROBOT, case, SETTINGS)  # accepted: 8 cables, the LP connecting path
        b = int(case.broken)
        assert bool(s.reached_sp) and bool(s.clean), s
        assert int(s.torque_saturated_steps) == 0 and int(s.plant_tension_violations) == 0
        assert int(s.connect_failed_steps) == 0 and int(s.line_infeasible_steps) == 0
        t, tau = np.asarray(traj.t), np.asarray(traj.tau)
        after = t > 0.5 + 1e-9
        live = np.arange(8) != b
        assert np.all(tau[after][:, b] == 0.0)  # the broken cable never pulls again
        assert tau[after][:, live].min() >= 5.0 - TENSION_TOL
        assert tau[after][:, live].max() <= 40.0 + TENSION_TOL
        # At rest at the SP the seven live cables hold the weight (sum tau_i u_i + m g = 0),
        # with the load spread: more than three strictly inside the bounds (the redundancy used;
        # the distribution closest to the middle leaves one at tau_min here).
        r_end = np.asarray(traj.r)[-1]
        np.testing.assert_allclose(r_end, np.asarray(case.sp), atol=2e-3)
        u = np.asarray(ROBOT.anchors) - r_end
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        weight = float(ROBOT.mass) * np.asarray(ROBOT.gravity)
        np.testing.assert_allclose(tau[-1] @ u + weight, 0.0, atol=0.05)  # N
        final = tau[-1, live]
        assert np.sum((final > 5.0 + 0.5) & (final < 40.0 - 0.5)) >= 4, final


def test_eight_cables_batch_equals_single(single):
    cases = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *CASES)
    batch = jax.device_get(jc.simulate_batch(ROBOT, cases, SETTINGS))
    for i, (_, s) in enumerate(single):
        for name, value in s._asdict().items():
            got = np.asarray(getattr(batch, name))[i]
            if np.asarray(value).dtype.kind == "f":
                np.testing.assert_allclose(got, value, rtol=1e-9, atol=1e-12, equal_nan=True)
            else:
                assert got == value, (i, name, got, value)


def test_iterative_connecting_path_is_refused_with_more_than_four_cables():
    st = jc.recovery.Settings(duration=2.0, connect="iterative")
    with pytest.raises(InputError, match='3 live cables.*connecting = "lp"'):
        check_case(ROBOT, CASES[0], st)


def test_a_study_of_an_eight_cable_robot_refuses_the_iterative_variant():
    from jaxcable.studies.spec import StudySpec
    from jaxcable.studies.states import FailureStates

    states = FailureStates(
        r_fail=np.array([[1.3, 1.0, 1.1]]),
        v_fail=np.zeros((1, 3)),
        t_fail=np.array([0.5]),
        broken=np.array([0]),
        sp=np.ones((1, 3)),
        in_workspace=np.array([True]),
    )
    with pytest.raises(InputError, match="'iterative' uses the iterative connecting path"):
        StudySpec(ROBOT, states, SETTINGS, planning=("actuator", "iterative"), sp={0: np.ones(3)})
