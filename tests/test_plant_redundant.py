"""The plant (:mod:`jaxcable.recovery.plant`) with 5 to 8 live cables (issue 17): the LCP's
tensions against the project's iterative reference (:func:`jaxcable.reference.lcp_tensions`,
projected Gauss-Seidel in NumPy), the warm-started solve against the enumeration, and a
trajectory of the 8-cable cube through slack and re-tightening against a NumPy integrator
built on that reference and against a finer step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import LAYOUT_BOXES, cube_robot, hexagon_robot

from jaxcable.recovery.plant import (
    plant_step,
    plant_tensions_exact,
    plant_tensions_warm,
    rest_state,
)
from jaxcable.recovery.redundant import distribute_exact
from jaxcable.reference import integrate_plant, lcp_tensions

STAB = 200.0
#: Projected Gauss-Seidel sweeps of the reference: converged here to ~1.4e-15 of the scale
#: (measured on these states: the same at 200 and 2,000; the motors' rho^2/jm dominates A).
ITERS = 200
#: Tensions against the reference, relative to the scale 1 + max tau.
TOL = 1e-12
LAYOUTS = {"hex6": hexagon_robot, "cube8": cube_robot}


def _inner_box(name):
    lo, hi = (np.asarray(x, float) for x in LAYOUT_BOXES[name])
    pad = 0.25 * (hi - lo)
    return lo + pad, hi - pad


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_lcp_tensions_match_the_iterative_reference_with_5_to_8_live(name):
    robot = LAYOUTS[name]()
    m = robot.n_cables
    rng = np.random.default_rng(11)
    lo, hi = _inner_box(name)
    exact = jax.jit(plant_tensions_exact)
    warm = jax.jit(plant_tensions_warm)
    live_counts, slack, refused = set(), 0, 0
    for i in range(48):
        r = rng.uniform(lo, hi)
        v = rng.normal(size=3) * 0.8
        st, l0 = rest_state(robot, jnp.asarray(r), jnp.asarray(v))
        # Calibration off by up to 0.2 mm: some cables start slack (beyond SLACK_TOL) or
        # stretched (the Baumgarte term pulls them back).
        l0 = l0 + jnp.asarray(rng.uniform(-2e-4, 2e-4, size=m))
        c = rng.uniform(-2.0, 0.6, size=m)
        n_broken = i % (m - 4)  # 5..m live
        alive = np.ones(m)
        alive[rng.choice(m, size=n_broken, replace=False)] = 0.0
        live_counts.add(int(alive.sum()))
        tau, taut, res = exact(robot, st, jnp.asarray(c), l0, jnp.asarray(alive), STAB)
        ref = lcp_tensions(robot, r, v, st.theta, st.omega, c, l0, alive, STAB, iterations=ITERS)
        scale = 1.0 + np.abs(ref).max()
        np.testing.assert_allclose(np.asarray(tau), ref, atol=TOL * scale)
        assert float(res) < 1e-12  # the LCP residual the rollout reports
        assert np.all(np.asarray(tau)[alive == 0] == 0.0)
        slack += int(np.any((np.asarray(taut) == 0) & (alive > 0)))
        # The warm start from a random guess: the solution, or refused (then the rollout
        # enumerates); from the solution's own set: always accepted, the same tensions.
        guess = jnp.asarray(rng.integers(0, 2, size=m).astype(float))
        tau_w, _, ok, res_w = warm(robot, st, jnp.asarray(c), l0, jnp.asarray(alive), STAB, guess)
        if bool(ok):
            np.testing.assert_allclose(np.asarray(tau_w), ref, atol=TOL * scale)
        else:
            assert float(res_w) > 0
            refused += 1
        tau_w, _, ok, _ = warm(robot, st, jnp.asarray(c), l0, jnp.asarray(alive), STAB, taut)
        assert bool(ok)
        np.testing.assert_allclose(np.asarray(tau_w), np.asarray(tau), atol=1e-10 * scale)
    assert live_counts == set(range(5, m + 1))
    assert slack >= 5 and refused >= 5  # the slack branch and the fallback are exercised


def _torques(robot, hold, t, xp=np):
    """Hold torques, with the four high cables paying out (+0.4 N m) for 10-25 ms: they go
    slack, the end effector drops, and they re-tighten when the hold torques return
    (``xp``: NumPy, or ``jax.numpy`` inside the scan)."""
    high = np.asarray(robot.anchors)[:, 2] > 1.0
    return xp.where(high & (t >= 0.010) & (t < 0.025), 0.4, xp.asarray(hold))


def _numpy_run(robot, st, l0, hold, dt, steps):
    """Semi-implicit Euler (eqs. 5, 15) in NumPy with the reference LCP tensions."""
    torques = [_torques(robot, hold, k * dt) for k in range(steps)]
    alive = np.ones((steps, robot.n_cables))
    r, _, tau = integrate_plant(
        robot, st.r, st.v, st.theta, st.omega, l0, torques, alive, dt, 1, STAB, iterations=ITERS
    )
    return r, tau


def _jax_run(robot, st, l0, hold, dt, steps):
    alive = jnp.ones(robot.n_cables)

    def step(state, k):
        c = _torques(robot, hold, k * dt, jnp)
        new, tau, taut = plant_step(robot, state, c, l0, alive, STAB, dt)
        return new, (new.r, tau, taut)

    return jax.device_get(jax.lax.scan(step, st, jnp.arange(steps))[1])


def test_eight_live_cables_through_slack_and_retightening():
    robot = cube_robot(tau_max=40.0)
    r0 = jnp.array([1.0, 1.1, 0.9])
    st, l0 = jax.jit(rest_state)(robot, r0, jnp.zeros(3))
    tau0 = np.asarray(jax.jit(distribute_exact)(robot, r0, jnp.zeros(3), jnp.ones(8)).tau)
    hold = -np.asarray(robot.rho) * tau0  # eq. 5 at rest: c = -rho tau
    dt, steps = 2.5e-4, 240  # 60 ms
    r_j, tau_j, taut_j = _jax_run(robot, st, l0, hold, dt, steps)
    high = np.asarray(robot.anchors)[:, 2] > 1.0
    slack_high = (np.asarray(taut_j)[:, high] == 0).all(axis=1)
    assert slack_high.any() and not slack_high[-40:].any()  # slack, then taut again
    assert np.all(np.asarray(taut_j)[-40:] == 1)  # every cable re-tightened
    # The NumPy integrator on the reference LCP: the same trajectory to rounding (measured:
    # positions bitwise equal, tensions within 3e-12 N; slack for 24 ms, a 15 mm drop, a
    # re-tightening peak of 107 N).
    r_n, tau_n = _numpy_run(robot, st, l0, hold, dt, steps)
    assert np.abs(r_j - r_n).max() < 1e-12
    assert np.abs(np.asarray(tau_j) - tau_n).max() < 1e-9
    # A 4x finer step: the first-order integrator's error through the slack phase and the
    # re-tightening (an impact of the inextensible cables) stays small (measured 0.046 mm).
    r_f, _, _ = _jax_run(robot, st, l0, hold, dt / 4, 4 * steps)
    assert np.abs(r_j - r_f[3::4]).max() < 2e-4
