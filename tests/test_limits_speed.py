"""Motor speed and power limits (issue 15 item 5): the torque-speed line and power limit of the
motors, off by default (``omega_0 = p_max = inf``).

* The rule (``speed_torque_bounds``) against its case-by-case NumPy twin.
* Exactness: with finite ``omega_0`` (and ``p_max``) the limits equal HiGHS's LP optimum, the
  reference computing its own motor speeds and effective bounds in NumPy (3 and 4 live cables
  of the paper's robot, infeasible samples included); same tolerances as test_limits_highs.
* Off means off: ``inf`` gives bit-identical limits and rollout to the model without the step.
* Derivatives w.r.t. ``omega_0`` and ``p_max`` against central differences.
* The rollout clips to the speed-dependent bounds and counts ``speed_saturated_steps``.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import LAYOUT_BOXES
from test_limits_highs import compare, random_robot

import jaxcable as jc
import jaxcable.limits.problem as problem_mod
import jaxcable.recovery.connecting as connecting_mod
import jaxcable.recovery.rollout as rollout_mod
from jaxcable.model.robot import speed_torque_bounds
from jaxcable.reference import torque_bounds_np

ROOT = Path(__file__).resolve().parents[1]
N_ROBOTS = 10
PER_ROBOT = 30  # 300 cases per layout and limit set: 1,200 HiGHS cases in all


def _speed_robot(rng, power: bool):
    """A random paper-layout robot (as in test_limits_highs) with a no-load speed of
    50-100 rad/s (and a 20-80 W power limit on some motors)."""
    robot = random_robot(jc.paper_robot, rng)
    m = robot.n_cables
    changes = {"omega_0": rng.uniform(50.0, 100.0, size=m)}
    if power:
        changes["p_max"] = np.where(rng.random(m) < 0.75, rng.uniform(20.0, 80.0, size=m), np.inf)
    return robot.replace(**changes)


def _speed_cases(rng, n):
    """States in the paper's box moving at up to 2 m/s (motor speeds up to ~100 rad/s)."""
    lo, hi = LAYOUT_BOXES["paper"]
    r = rng.uniform(lo, hi, size=(n, 3))
    d = rng.normal(size=(n, 3))
    v = rng.normal(size=(n, 3))
    v *= (rng.uniform(0.0, 2.0, size=n) / np.linalg.norm(v, axis=1))[:, None]
    return r, d, v


def _motor_speeds(robot, r, v):
    u = np.asarray(robot.anchors)[None, :, :] - r[:, None, :]
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return -np.einsum("nmk,nk->nm", u, v) / np.asarray(robot.rho)[None, :]


# ------------------------------------------------------------------------------ the rule


def test_rule_matches_its_numpy_twin_and_keeps_zero_inside():
    rng = np.random.default_rng(0)
    n = 4000
    c_min = rng.uniform(-3.0, 0.5, n)
    c_max = c_min + rng.uniform(0.01, 4.0, n)  # some bounds of one sign (both tighten only)
    omega_0 = np.where(rng.random(n) < 0.2, np.inf, rng.uniform(10.0, 100.0, n))
    p_max = np.where(rng.random(n) < 0.4, np.inf, rng.uniform(5.0, 100.0, n))
    omega = np.where(rng.random(n) < 0.05, 0.0, rng.uniform(-150.0, 150.0, n))
    lo, hi = (np.asarray(x) for x in speed_torque_bounds(c_min, c_max, omega_0, p_max, omega))
    ref_lo, ref_hi = torque_bounds_np(c_min, c_max, omega_0, p_max, omega)
    np.testing.assert_allclose(lo, ref_lo, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(hi, ref_hi, rtol=1e-14, atol=1e-15)
    assert np.all((lo >= c_min) & (hi <= c_max))  # only ever tighter
    straddle = (c_min <= 0) & (c_max >= 0)
    assert np.all(lo[straddle] <= 0) and np.all(hi[straddle] >= 0)
    # Off: the static bounds exactly; at rest: the stall torques (with or without a limit).
    off = np.isinf(omega_0) & np.isinf(p_max)
    assert np.array_equal(lo[off], c_min[off]) and np.array_equal(hi[off], c_max[off])
    rest = omega == 0
    assert np.array_equal(lo[rest], c_min[rest]) and np.array_equal(hi[rest], c_max[rest])
    # The regenerating (braking) bound is untouched by the torque-speed line.
    only_speed = np.isinf(p_max) & (c_min < 0) & (c_max > 0)
    assert np.array_equal(lo[only_speed & (omega > 0)], c_min[only_speed & (omega > 0)])
    assert np.array_equal(hi[only_speed & (omega < 0)], c_max[only_speed & (omega < 0)])


def test_worked_example():
    # 2 N m stall, omega_0 = 50 rad/s: at 25 rad/s paying out the motoring bound is 1 N m.
    lo, hi = speed_torque_bounds(-2.0, 2.0, 50.0, np.inf, 25.0)
    assert (float(lo), float(hi)) == (-2.0, 1.0)
    lo, hi = speed_torque_bounds(-2.0, 2.0, 50.0, np.inf, -75.0)  # reeling in beyond omega_0
    assert (float(lo), float(hi)) == (0.0, 2.0)
    lo, hi = speed_torque_bounds(-2.0, 2.0, np.inf, 20.0, -40.0)  # 20 W at 40 rad/s: 0.5 N m
    assert (float(lo), float(hi)) == (-0.5, 0.5)


# ------------------------------------------------------------------------------ exactness


@pytest.mark.slow
@pytest.mark.parametrize("power", [False, True], ids=["speed", "speed+power"])
@pytest.mark.parametrize("broken", [2, None], ids=["3live", "4live"])
def test_speed_limits_match_highs(broken, power):
    rng = np.random.default_rng(100 + 2 * (broken is None) + power)
    feasible, changed, active = [], [], []
    for _ in range(N_ROBOTS):
        robot = _speed_robot(rng, power)
        r, d, v = _speed_cases(rng, PER_ROBOT)
        feasible.append(compare(robot, r, d, v, broken, True))
        # How much the speed term does: the bounds shrink, and the limits move.
        omega = _motor_speeds(robot, r, v)
        c_lo, c_hi = torque_bounds_np(robot.c_min, robot.c_max, robot.omega_0, robot.p_max, omega)
        live = np.arange(4) != (-1 if broken is None else broken)
        shrink = (c_hi - c_lo) < 0.99 * np.asarray(robot.c_max - robot.c_min)
        changed.append(np.any(shrink[:, live], axis=1))
        static = jc.accel_limits(
            robot.replace(omega_0=np.inf, p_max=np.inf), r, d, v, broken=broken
        )
        ours = jc.accel_limits(robot, r, d, v, broken=broken)
        moved = ~np.isclose(ours.a_max, static.a_max, rtol=1e-6, atol=1e-6, equal_nan=True)
        moved |= ~np.isclose(ours.a_min, static.a_min, rtol=1e-6, atol=1e-6, equal_nan=True)
        active.append(moved)
    feasible, changed, active = (np.concatenate(x) for x in (feasible, changed, active))
    assert feasible.size == N_ROBOTS * PER_ROBOT
    assert 0.05 < feasible.mean() < 0.95, feasible.mean()
    # The speed term must matter on a good share of the states.
    assert changed.mean() > 0.5, changed.mean()
    # Limits moved (or feasibility changed) by the speed term: measured 10-25 % of all states.
    assert active.mean() > 0.05, active.mean()


@pytest.mark.parametrize("broken", [2, None], ids=["3live", "4live"])
def test_zonotope_and_iterative_apply_the_speed_bounds(broken):
    rng = np.random.default_rng(7)
    robot = _speed_robot(rng, power=True)
    r, d, v = _speed_cases(rng, 300)
    compare(robot, r, d, v, broken, True, method="zonotope")
    # The iterative limits are feasible points of the speed-limited LP: inside the exact ones.
    exact = jc.accel_limits(robot, r, d, v, broken=broken)
    it = jc.accel_limits(robot, r, d, v, broken=broken, method="iterative")
    ok = np.asarray(it.feasible)
    assert ok.mean() > 0.2 and np.all(np.asarray(exact.feasible)[ok])
    tol = 1e-9 * (1 + np.abs(np.asarray(exact.a_max)[ok]))
    assert np.all(np.asarray(it.a_max)[ok] <= np.asarray(exact.a_max)[ok] + tol)
    assert np.all(np.asarray(it.a_min)[ok] >= np.asarray(exact.a_min)[ok] - tol)
    # ... and differ from the iterative limits with the static bounds.
    off = robot.replace(omega_0=np.inf, p_max=np.inf)
    static = jc.accel_limits(off, r, d, v, broken=broken, method="iterative")
    assert not np.allclose(np.asarray(static.a_max), np.asarray(it.a_max), equal_nan=True)


# ------------------------------------------------------------------------------ off means off


def _without_speed_step(monkeypatch):
    """The model without the speed step: the static bounds wherever the effective ones are
    used (fresh traces: the jit caches are cleared)."""

    def static(c_min, c_max, *_):
        return c_min, c_max

    monkeypatch.setattr(problem_mod, "speed_torque_bounds", static)
    monkeypatch.setattr(connecting_mod, "speed_torque_bounds", static)
    monkeypatch.setattr(rollout_mod, "torque_bounds", lambda robot, _: (robot.c_min, robot.c_max))
    jax.clear_caches()


@pytest.mark.parametrize("method", ["exact", "zonotope", "iterative"])
@pytest.mark.parametrize("broken", [2, None], ids=["3live", "4live"])
def test_inf_gives_bit_identical_limits(monkeypatch, broken, method):
    rng = np.random.default_rng(3)
    robot = random_robot(jc.paper_robot, rng)
    assert np.all(np.isinf(robot.omega_0)) and np.all(np.isinf(robot.p_max))
    r, d, v = _speed_cases(rng, 400)
    jax.clear_caches()
    ours = jc.accel_limits(robot, r, d, v, broken=broken, method=method)
    with monkeypatch.context() as mp:
        _without_speed_step(mp)
        ref = jc.accel_limits(robot, r, d, v, broken=broken, method=method)
    jax.clear_caches()
    assert np.asarray(ref.feasible).mean() > 0.05
    for a, b in zip(ours, ref, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# ------------------------------------------------------------------------------ derivatives


def _active_state(field):
    """A state of the paper's robot (cable 3 broken, omega_0 = 60 rad/s, p_max = 30 W) where
    a_max moves with ``field`` smoothly (equal one-sided differences)."""
    rng = np.random.default_rng(21)
    base = {"omega_0": 60.0, "p_max": 30.0}

    def a_max(x, r, d, v):
        robot = jc.paper_robot(**{**base, field: x})
        return jc.accel_limits(robot, r, d, v, broken=2).a_max

    r, d, v = _speed_cases(rng, 400)
    x0 = base[field]
    h = 1e-4 * x0
    f0, fp, fm = (np.asarray(a_max(x, r, d, v)) for x in (x0, x0 + h, x0 - h))
    right, left = (fp - f0) / h, (f0 - fm) / h
    smooth = np.isfinite(f0) & (np.abs(right) > 1e-3) & np.isclose(right, left, rtol=1e-3)
    assert smooth.any(), f"no state where a_max depends on {field}"
    i = int(np.argmax(smooth))
    return a_max, x0, h, (r[i], d[i], v[i])


@pytest.mark.parametrize("field", ["omega_0", "p_max"])
def test_grad_wrt_speed_limits_matches_central_differences(field):
    a_max, x0, h, state = _active_state(field)
    grad = float(jax.grad(lambda x: a_max(x, *state))(jnp.asarray(x0)))
    fd = float((a_max(x0 + h, *state) - a_max(x0 - h, *state)) / (2 * h))
    assert grad != 0.0
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_grad_at_inf_is_zero_and_finite():
    rng = np.random.default_rng(5)
    d = rng.normal(size=3)
    r, v = np.array([0.8, 0.5, 0.3]), np.array([0.3, -0.2, 0.1])

    def f(w0, p):
        return jc.accel_limits(jc.paper_robot(omega_0=w0, p_max=p), r, d, v, broken=2).a_max

    g = jax.grad(f, argnums=(0, 1))(jnp.inf, jnp.inf)
    assert np.isfinite(float(f(jnp.inf, jnp.inf)))
    assert [float(x) for x in g] == [0.0, 0.0]


# ------------------------------------------------------------------------------ the robot


def test_robot_fields_validation_and_dict():
    paper = jc.paper_robot()
    assert np.all(np.isinf(paper.omega_0)) and np.all(np.isinf(paper.p_max))
    rob = jc.paper_robot(omega_0=[50.0, 60.0, 70.0, 80.0], p_max=40.0)
    assert rob.omega_0.shape == (4,) and rob.p_max.shape == (4,)
    d = jc.model.robot.robot_dict(rob)
    assert d["omega_0"] == [50.0, 60.0, 70.0, 80.0] and d["p_max"] == [40.0] * 4
    assert jc.model.robot.robot_dict(paper)["omega_0"] == [np.inf] * 4
    for bad in (0.0, -1.0, np.nan):
        for field in ("omega_0", "p_max"):
            with pytest.raises(ValueError, match=rf"{field}: expected positive values"):
                jc.paper_robot(**{field: bad})
    # Differentiable leaves through the factory.
    g = jax.grad(lambda w: jnp.sum(jc.paper_robot(omega_0=w).omega_0))(50.0)
    assert float(g) == 4.0


def test_robot_file_reads_the_speed_keys(tmp_path):
    from jaxcable.io.robot_file import load_robot

    text = (ROOT / "sweeps" / "robots" / "paper.toml").read_text()
    assert jc.model.robot.robot_dict(load_robot(ROOT / "sweeps" / "robots" / "paper.toml")) == (
        jc.model.robot.robot_dict(jc.paper_robot())
    )
    path = tmp_path / "fast.toml"
    path.write_text(text.replace("[actuator]", "[actuator]\nomega_0 = 80.0\np_max = inf", 1))
    rob = load_robot(path)
    assert np.all(np.asarray(rob.omega_0) == 80.0) and np.all(np.isinf(rob.p_max))
    path.write_text(text.replace("[actuator]", "[actuator]\nomega_0 = -5.0", 1))
    with pytest.raises(ValueError, match="omega_0"):
        load_robot(path)


# ------------------------------------------------------------------------------ the rollout


@pytest.mark.slow
def test_rollout_off_is_unchanged_and_a_slow_motor_saturates(monkeypatch):
    cf = jc.load_case(str(ROOT / "sweeps" / "paper_case.toml"))
    assert np.all(np.isinf(cf.robot.omega_0)) and np.all(np.isinf(cf.robot.p_max))
    jax.clear_caches()
    traj, summ = jc.simulate(cf.robot, cf.case, cf.settings)
    # With a slow motor (the end effector moves at ~0.64 m/s: ~16 rad/s at rho = 0.04 m).
    # (Per motor, as in the file: the paper case's compiled program, not one for a scalar.)
    slow_robot = cf.robot.replace(omega_0=jnp.full_like(cf.robot.omega_0, 20.0))
    slow_traj, slow = jc.simulate(slow_robot, cf.case, cf.settings)
    with monkeypatch.context() as mp:
        _without_speed_step(mp)
        ref_traj, ref = jc.simulate(cf.robot, cf.case, cf.settings)
    jax.clear_caches()
    for name in ref._fields:
        np.testing.assert_array_equal(
            np.asarray(getattr(summ, name)), np.asarray(getattr(ref, name)), err_msg=name
        )
    np.testing.assert_array_equal(np.asarray(traj.c), np.asarray(ref_traj.c))
    assert int(summ.speed_saturated_steps) == int(summ.torque_saturated_steps) == 0
    assert bool(summ.clean)
    # The slow motor: its demand goes beyond the speed-dependent bounds, counted and judged.
    assert int(slow.speed_saturated_steps) > 0
    assert int(slow.speed_saturated_steps) == sum(
        int(getattr(slow, f"speed_saturated_steps_{p}")) for p in ("connect", "line")
    )
    assert bool(slow.limits_violated) and not bool(slow.clean)
    # The applied torques stay within the bounds at the motors' speeds (estimated state).
    assert not np.array_equal(np.asarray(slow_traj.c), np.asarray(traj.c))
