"""The recovery strategy: plant (LCP tensions against an independent solver, slack, failure,
integrator against a finer step, direct kinematics), connecting path (LP against HiGHS,
feasible and infeasible; the iterative method's constraints), planner (quintic, the three
scenarios on synthetic limits), the rollout (paper case quality bar, variants, vmap, grad
against finite differences), case files and the CLI."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable.chunks import decode_attr
from jaxcable.cli import main
from jaxcable.errors import ConfigError
from jaxcable.io import load_case
from jaxcable.limits import slice_barycentre, static_equilibrium
from jaxcable.model.vectors import insert_live, pairs, select_live
from jaxcable.recovery import Settings, line_rollout, simulate
from jaxcable.recovery import planner as pl
from jaxcable.recovery.connecting import connect_iterative, connect_lp, moving_frame
from jaxcable.recovery.plant import plant_derivatives, plant_tensions, rest_state
from jaxcable.reference import connect_lp_highs, lcp_tensions

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"
SP = jnp.array([0.55, 0.6, 0.3])
sim = simulate  # jitted: these tests and recovery_results (report) share its compilations


# ------------------------------------------------------------------ workspace and safe pose


def test_residual_workspace_and_barycentre(paper):
    bary = slice_barycentre(paper, 0.3, 2)
    np.testing.assert_allclose(bary[:2], [0.80, 0.53], atol=0.01)  # the notes' triangle
    pts = np.array([[0.55, 0.6, 0.3], [0.8, 0.53, 0.3], [1.85, 0.55, 0.4], [2.3, 1.5, 0.3]])
    assert static_equilibrium(paper, pts, 2).tolist() == [True, True, False, False]
    assert bool(static_equilibrium(paper, pts[2], None))  # intact: holdable


def test_slices_are_remembered_by_value(paper, monkeypatch):
    """A slice asked for again (a study's safe poses, its plots, its checks) is not computed
    again; another robot, height or broken cable is, and a returned array can be changed
    without changing the next answer."""
    from jaxcable.limits import workspace

    calls = []
    real = workspace.static_equilibrium
    monkeypatch.setattr(
        workspace, "static_equilibrium", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    monkeypatch.setattr(workspace, "_SLICES", {})
    xs, ys, mask = workspace.slice_mask(paper, 0.3, 2, n=41)
    assert len(calls) == 1
    mask[:] = False  # the caller's copy
    again = workspace.slice_mask(jc.paper_robot(), 0.3, jnp.asarray(2), n=41)  # equal values
    assert len(calls) == 1 and again[2].any()
    np.testing.assert_array_equal(again[0], xs)
    for other in (
        (jc.paper_robot(mass=1.5), 0.3, 2),
        (paper, 0.35, 2),
        (paper, 0.3, 1),
        (paper, 0.3, None),
    ):
        before = len(calls)
        fresh = workspace.slice_mask(*other, n=41)
        assert len(calls) == before + 1, other  # a new input: computed
        np.testing.assert_array_equal(fresh[2], workspace._slice_mask(*other, 41, False)[2])


# ------------------------------------------------------------------ plant


def test_static_hold_and_free_fall(paper):
    r = jnp.array([1.2, 0.7, 0.3])
    st, l0 = rest_state(paper, r, jnp.zeros(3))
    s = jc.kinematics.structure_matrix(paper.anchors, r)
    w = -paper.mass * paper.gravity
    tau_star = 20.0 + jnp.linalg.pinv(s) @ (w - s @ jnp.full(4, 20.0))
    ones = jnp.ones(4)
    rdd, thdd, tau, taut = plant_derivatives(paper, st, -paper.rho * tau_star, l0, ones, 200.0)
    np.testing.assert_allclose(tau, tau_star, rtol=1e-12)
    np.testing.assert_allclose(rdd, 0.0, atol=1e-12)
    # Pushing torques: every cable goes slack and the end effector falls freely.
    rdd, _, tau, taut = plant_derivatives(paper, st, jnp.full(4, 2.0), l0, ones, 200.0)
    np.testing.assert_allclose(rdd, paper.gravity, atol=1e-12)
    assert float(jnp.max(tau)) == 0.0 and float(jnp.max(taut)) == 0.0


def test_lcp_tensions_match_an_iterative_solver(paper):
    rng = np.random.default_rng(3)
    slack_cases = 0

    @jax.jit  # (one program: eagerly, each operation dispatches on its own)
    def solve(r, v, c, alive):
        st, l0 = rest_state(paper, r, v)
        return st, l0, plant_tensions(paper, st, c, l0, alive, 200.0)

    for _ in range(60):
        r = rng.uniform([0.3, 0.3, -0.2], [2.1, 1.3, 0.7])
        v = rng.normal(size=3) * 0.8
        c = rng.uniform(-2.0, 0.6, size=4)
        alive = (np.arange(4) != rng.integers(0, 5)).astype(float)  # sometimes all alive
        st, l0, (tau, taut) = solve(jnp.asarray(r), jnp.asarray(v), jnp.asarray(c), alive)
        ref = lcp_tensions(paper, r, v, st.theta, st.omega, c, l0, alive, 200.0)
        np.testing.assert_allclose(tau, ref, atol=1e-7, rtol=1e-7)
        assert np.all(np.asarray(tau) >= 0) and np.all(np.asarray(tau)[alive == 0] == 0)
        slack_cases += int(np.any((np.asarray(taut) == 0) & (alive > 0)))
    assert slack_cases >= 5  # the slack branch is exercised, not only all-taut states


@pytest.fixture(scope="module")
def paper_run():
    _loaded = load_case(SWEEPS / "paper_case.toml")
    robot, case, settings = _loaded.robot, _loaded.case, _loaded.settings
    traj, summary = sim(robot, case, settings)
    return robot, case, settings, traj, summary


def test_failure_event(paper_run):
    robot, case, settings, traj, _ = paper_run
    t = np.asarray(traj.t)
    tau, c = np.asarray(traj.tau), np.asarray(traj.c)
    before, after = t <= 0.5, t > 0.5 + 1e-9
    assert np.all(tau[before, 2] > robot.tau_min[2] - 0.5)  # cable 3 pulls before...
    assert np.all(tau[after, 2] == 0.0) and np.all(c[after, 2] == 0.0)  # ...never after
    assert np.all(np.asarray(traj.phase)[before] == 0)
    assert np.asarray(traj.phase)[np.searchsorted(t, 0.5 + 1e-9)] == 1


def test_integrator_against_a_finer_step_and_direct_kinematics(paper_run):
    robot, case, settings, traj, summary = paper_run
    fine, fine_summary = sim(robot, case, dataclasses.replace(settings, substeps=16))
    # First-order integrator, 4x finer step: differences of ~0.1 mm along the whole path.
    assert np.abs(np.asarray(traj.r) - np.asarray(fine.r)).max() < 5e-4
    assert abs(float(summary.connecting_path_s - fine_summary.connecting_path_s)) <= 2e-3
    # The controller's position (direct kinematics of encoder lengths) tracks the true one.
    err = np.abs(np.asarray(traj.r_est)[1:] - np.asarray(traj.r)[:-1]).max()
    assert err < 5e-5, err


# ------------------------------------------------------------------ connecting path


# The paper robot's connecting LP is nearly always feasible; weaker motors and lower tension
# limits give infeasible states too.
CONNECT_ROBOTS = ({}, {"c_min": -0.6}, {"tau_max": 15.0}, {"tau_min": 15.0, "tau_max": 25.0})


def test_connecting_lp_matches_highs_feasible_and_infeasible():
    rng = np.random.default_rng(5)
    counts = {"feasible": 0, "infeasible": 0}
    f = jax.jit(connect_lp, static_argnames="actuator")
    # The planning variant as data: one program, the torque rows selected by a traced flag.
    g = jax.jit(lambda robot, r, v, act: connect_lp(robot, r, v, SP, 2, actuator=act))
    frame = jax.jit(moving_frame)  # (eagerly, ~20 dispatches per call)
    for i in range(400):
        robot = jc.paper_robot(**CONNECT_ROBOTS[i % 4])
        r = rng.uniform([0.1, 0.1, -0.4], [2.3, 1.5, 0.8])
        v = rng.normal(size=3) * rng.choice([0.3, 2.0])
        act = bool((i // 4) % 2)
        out = f(robot, jnp.asarray(r), jnp.asarray(v), SP, 2, actuator=act)
        ref = connect_lp_highs(robot, r, v, np.asarray(SP), 2, act)
        assert bool(out.ok) == (ref is not None), (r, v, act)
        as_data = g(robot, jnp.asarray(r), jnp.asarray(v), jnp.asarray(act))
        assert bool(as_data.ok) == bool(out.ok)
        np.testing.assert_allclose(as_data.force, out.force, rtol=1e-10, atol=1e-10)
        if ref is None:
            counts["infeasible"] += 1
            continue
        counts["feasible"] += 1
        _, y, _, _ = frame(jnp.asarray(r), jnp.asarray(v), SP)
        # The optimum -f.y' (the regulariser weight 1e-6 can move the argmax by that much).
        np.testing.assert_allclose(float(out.force @ y), ref[0] @ np.asarray(y), atol=1e-4)
    assert counts["feasible"] >= 60 and counts["infeasible"] >= 30, counts


def test_iterative_connecting_path_respects_constraints(paper):
    rng = np.random.default_rng(7)

    @jax.jit  # (one program: eagerly, each operation compiles on its own)
    def both(r, v):
        c0, big_c = jc.kinematics.torque_map(paper, r, v)
        frame = moving_frame(r, v, SP)
        return (
            connect_iterative(paper, r, v, SP, 2),
            connect_lp(paper, r, v, SP, 2),
            c0,
            big_c,
            frame,
        )

    for _ in range(40):
        r = jnp.asarray(rng.uniform([0.3, 0.3, 0.0], [2.1, 1.3, 0.6]))
        v = jnp.asarray(rng.normal(size=3) * 0.6)
        it, lp, c0, big_c, (d, y, z, _) = both(r, v)
        if not bool(it.ok):
            continue
        assert abs(float(it.force @ z)) < 1e-9 and float(it.force @ d) >= -1e-9
        live = np.array([0, 1, 3])
        tau = np.asarray(it.tau)
        assert np.all(tau[live] >= 5 - 1e-7) and np.all(tau[live] <= 50 + 1e-7)
        c = np.asarray(c0 + big_c @ it.tau)[live]
        assert np.all(c >= -2 - 1e-7) and np.all(c <= 2 + 1e-7)
        # The LP is optimal: it brakes at least as hard as the iterative method.
        assert float(-lp.force @ y) >= float(-it.force @ y) - 1e-7


# ------------------------------------------------------------------ planner


def test_quintic_boundary_conditions():
    c = pl.quintic(jnp.asarray(0.0), 0.64, 3.0, 1.3, 0.9)
    np.testing.assert_allclose(pl.quintic_eval(c, 0.0), (0.0, 0.64, 3.0), atol=1e-12)
    np.testing.assert_allclose(pl.quintic_eval(c, 0.9), (1.3, 0.0, 0.0), atol=1e-12)
    # Bang-bang time: accelerate at a then brake at -a covers L and ends at rest.
    L, v0, a = 1.3, 0.64, 4.0
    T = float(pl.bang_bang_time(L, v0, a))
    t1 = (T - v0 / a) / 2
    dist = v0 * t1 + a * t1**2 / 2 + (v0 + a * t1) ** 2 / (2 * a)
    assert abs(dist - L) < 1e-12


# Ideal tracking integrated with explicit Euler at 1 ms ends within ~0.5 mm of the target.
LINE_TOL = 2e-3


def _synthetic_line(v0, L, lo, hi, steps=6000, dt=1e-3, max_replans=4):
    """The planner along x with constant limits [lo, hi] and ideal tracking. Returns the end
    position, whether the line finished, the scenario, and per step the position, the command
    along the line, the mode, and whether the law's command was clipped to the limits."""
    sp = jnp.array([L, 0.0, 0.0])

    def limits_fn(r, d, v):
        return jnp.asarray(lo), jnp.asarray(hi)

    r = jnp.zeros(3)
    v = jnp.array([v0, 0.0, 0.0])
    state, _ = pl.line_plan_checked(limits_fn, r, v, sp, 0.0)

    def step(carry, k):
        r, v, state, done = carry
        t = k * dt
        out = pl.line_advance(
            state,
            r,
            v,
            t,
            sp,
            limits_fn,
            resolution=0.0,
            kp=400.0,
            kd=40.0,
            max_replans=max_replans,
        )
        back = pl.line_replan(out, pl.line_plan_checked(limits_fn, r, v * 0, sp, t)[0], t)
        out = jax.tree_util.tree_map(lambda a, b: jnp.where(out.replan, a, b), back, out)
        new = jax.tree_util.tree_map(lambda x, y: jnp.where(done, x, y), state, out.state)
        acc = jnp.where(done, 0.0, out.a_along) * new.d
        v = jnp.where(done, v * 0, v + dt * acc)
        fin = out.done | out.exhausted
        trace = (r[0], acc @ jnp.array([1.0, 0, 0]), new.mode, ~done & out.clipped)
        return (r + dt * v, v, new, done | fin), trace

    (r, v, state, done), (x, a, mode, clipped) = jax.lax.scan(
        step, (r, v, state, False), jnp.arange(steps)
    )
    return dict(
        end=float(r[0]),
        done=bool(done),
        scenario=int(state.scenario),
        x=np.asarray(x),
        a=np.asarray(a),
        mode=np.asarray(mode),
        clipped=np.asarray(clipped),
    )


def test_planner_scenario_1_feasible_polynomial():
    out = _synthetic_line(0.64, 1.3, -20.0, 20.0)
    assert out["done"] and out["scenario"] == pl.Scenario.FEASIBLE
    assert abs(out["end"] - 1.3) < LINE_TOL
    # The law itself respects the limits: it is followed without a single clip or brake.
    assert not out["clipped"].any() and set(out["mode"].tolist()) == {pl.Mode.FOLLOW}


def test_planner_scenario_2_brake_to_p_then_stop_at_sp():
    # Stopping needs 1.25 m/s^2 on average over 1.3 m, within the 1.3 limit, but no quintic
    # (deeper than its average deceleration) fits: brake at the limit to P, then the last law.
    out = _synthetic_line(1.8, 1.3, -1.3, 20.0)
    assert out["scenario"] == pl.Scenario.BRAKE_TO_P and out["done"]
    assert abs(out["end"] - 1.3) < LINE_TOL and out["x"].max() <= 1.3 + 1e-3  # not past the SP
    braking = out["mode"] == pl.Mode.BRAKE
    assert braking.any() and np.allclose(out["a"][braking][1:], -1.3)  # at the limit, to P
    # The last law, from P, stays within the limits with no clip: what P_MARGIN is for.
    final = out["mode"] == pl.Mode.FINAL
    assert final.sum() > 100 and not out["clipped"][final].any()


def test_planner_p_margin_is_what_keeps_the_last_law_feasible(monkeypatch):
    # The paper's P (a constant deceleration of exactly |lo| from P) gives a last law that
    # dips to 1.375 times the limit: with P_MARGIN = 1 the clip count detects it.
    monkeypatch.setattr(pl, "P_MARGIN", 1.0)
    out = _synthetic_line(1.8, 1.3, -1.3, 20.0)
    final = out["mode"] == pl.Mode.FINAL
    assert final.any() and out["clipped"][final].sum() > 10


def test_planner_scenario_3_pass_stop_and_return():
    # v0^2 / (2 * 1.0) = 1.62 m > 1.3 m: cannot stop before the SP.
    out = _synthetic_line(1.8, 1.3, -1.0, 20.0)
    assert out["scenario"] == pl.Scenario.OVERSHOOT_AND_RETURN and out["done"]
    assert abs(out["end"] - 1.3) < LINE_TOL
    assert out["x"].max() > 1.3 + 0.2  # it went past the SP and came back
    assert (out["mode"] == pl.Mode.OVERSHOOT).any() and not out["clipped"].any()
    # First a feasible polynomial wherever one exists:
    assert _synthetic_line(1.5, 1.3, -1.5, 20.0)["scenario"] == pl.Scenario.FEASIBLE
    # No new law left at the stop: the line gives up there (flagged), never brakes for ever.
    out = _synthetic_line(1.8, 1.3, -1.0, 20.0, max_replans=0)
    assert out["done"] and out["x"].max() > 1.3 + 0.2 and abs(out["end"] - 1.3) > 0.2


def _brake_state(sv_sign, replans):
    d = jnp.array([1.0, 0.0, 0.0])
    state = pl.line_plan(jnp.zeros(3), jnp.zeros(3), jnp.array([1.3, 0.0, 0.0]), 0.0, 1.0)
    return dataclasses.replace(
        state, mode=jnp.asarray(pl.Mode.BRAKE), replans=jnp.asarray(replans)
    ), sv_sign * 0.2 * d


def test_planner_labels_a_stop_short_of_the_sp_and_a_spent_budget():
    def limits_fn(r, d, v):
        return jnp.asarray(-0.01), jnp.asarray(5.0)  # too weak to reach P at once

    kw = dict(resolution=0.0, kp=400.0, kd=40.0, max_replans=2)
    sp = jnp.array([1.3, 0.0, 0.0])
    state, v = _brake_state(-1.0, 0)  # braking, stopped 0.5 m before the SP
    out = pl.line_advance(state, jnp.array([0.5, 0, 0]), v, 1.0, sp, limits_fn, **kw)
    assert bool(out.replan) and not bool(out.exhausted)
    # Not scenario 3 (the SP was never passed): a stop short of it, then a new line forward.
    assert int(out.state.scenario) == pl.Scenario.STOPPED_SHORT
    state, v = _brake_state(-1.0, 2)  # ... with the budget of new laws spent
    out = pl.line_advance(state, jnp.array([0.5, 0, 0]), v, 1.0, sp, limits_fn, **kw)
    assert bool(out.exhausted) and not bool(out.replan)
    state, v = _brake_state(+1.0, 0)  # still moving towards the SP: keep braking
    out = pl.line_advance(state, jnp.array([0.5, 0, 0]), v, 1.0, sp, limits_fn, **kw)
    assert not bool(out.replan) and not bool(out.exhausted)
    assert float(out.a_along) == -0.01


def test_fig8_motion_laws_on_the_engine_limits(paper):
    e = jnp.array([1.85, 0.55, 0.4]) - SP
    e = e / jnp.linalg.norm(e)
    tr = line_rollout(paper, SP + 1.3 * e, -0.64 * e, SP, 2, Settings(duration=3.0))
    x = np.asarray(tr.x)
    assert int(tr.scenario) == 1 and abs(x[-1]) < 1e-4
    # Scenario 1 on the engine's (position- and speed-dependent) limits: the planned law is
    # followed in mode FOLLOW from start to end, and its command is inside the limits with a
    # margin (not at a clip).
    line = np.isfinite(np.asarray(tr.lo))
    assert set(np.asarray(tr.mode)[line].tolist()) == {pl.Mode.FOLLOW}
    a, lo, hi = np.asarray(tr.a)[line], np.asarray(tr.lo)[line], np.asarray(tr.hi)[line]
    assert np.all(a > lo + 1e-3) and np.all(a < hi - 1e-3)


def _linear(lo, hi, k=1.0):  # position- and speed-dependent limits, ``[lo, hi]`` at the origin
    def fn(r, d, v):
        return lo + 0.1 * k * r[0] - 0.05 * (v @ d), hi + 0.2 * k * r[1] + 0.1 * (v @ d)

    return fn


#: (limits, distance to the SP [m], speed towards it [m/s]): the paper's law passes; it does
#: not and a later candidate does; none does (the plan starts braking). Eager calls on closed
#: forms: the engine's limits kernel would cost ~10 s here; the rollout tests cover it.
SEARCH_CASES = (
    (_linear(-4.0, 1.0), 1.0, -1.0),
    (_linear(-4.0, 4.0), 1.0, -0.3),
    (_linear(-0.2, 0.3), 1.0, -1.5),
)


def test_gather_free_pairs_and_live_cables_equal_the_indexed_ones():
    """The connecting LP's gather-free helpers: :func:`pairs` gives ``x[i], x[j]`` for
    ``numpy.triu_indices`` (batched rows too), :func:`insert_live` puts the live cables back
    at their indices, with the fill at the broken one, for a traced ``broken``."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, 13)))
    i, j = np.triu_indices(13, k=1)
    xi, xj = pairs(x)
    np.testing.assert_array_equal(np.asarray(xi), np.asarray(x)[:, i])
    np.testing.assert_array_equal(np.asarray(xj), np.asarray(x)[:, j])
    vals = jnp.asarray([11.0, 22.0, 33.0])

    @jax.jit
    def back(b):
        full = jnp.stack(insert_live(list(vals), b, jnp.asarray(-1.0)))
        return full, jnp.stack(select_live(list(full), b))

    for b in range(4):
        full, live = back(jnp.int32(b))
        want = np.insert(np.asarray(vals), b, -1.0)
        np.testing.assert_array_equal(np.asarray(full), want)
        np.testing.assert_array_equal(np.asarray(live), np.asarray(vals))


@pytest.mark.parametrize("candidates", [3, 7, 10])
def test_grouped_search_takes_the_first_admissible_law_of_the_whole_order(candidates):
    """The search checks ``DURATIONS_PER_CHECK`` durations (all their laws) per iteration: on a
    batch of limits and speeds, its law is the exhaustive rule's (every law checked: the
    shortest admissible ``T`` first, then the earlier ``a0``), for numbers of durations that
    the groups divide and that they do not (the last group's extra duration is no candidate),
    with the winner in the first and in a later slot of a group, and where none is
    admissible."""
    e = jnp.array([1.85, 0.55, 0.4]) - SP
    e = e / jnp.linalg.norm(e)
    rng = np.random.default_rng(candidates)
    n = 160
    lo = jnp.asarray(rng.uniform(-5.0, -0.05, n))
    hi = jnp.asarray(rng.uniform(0.05, 5.0, n))
    speed = jnp.asarray(rng.uniform(-1.8, 0.3, n))
    dist = jnp.asarray(rng.uniform(0.2, 1.5, n))

    def one(lo_, hi_, s_, d_):
        fn = _linear(lo_, hi_)
        r, v = SP + d_ * e, s_ * e
        plan, ok = pl.line_plan_checked(fn, r, v, SP, 0.0, candidates=candidates)
        _, a0s, Ts, check = pl._search(fn, r, v, SP, 0.0, candidates, 16, 0, 1, None)
        grid = jax.vmap(lambda T: jax.vmap(lambda a: check(a, T)[0])(a0s))(Ts)  # (T, a0)
        return plan.T, plan.mode, ok, grid, Ts

    T, mode, ok, grid, Ts = jax.jit(jax.vmap(one))(lo, hi, speed, dist)
    grid, firsts = np.asarray(grid), []
    for b in range(n):
        flat = grid[b].reshape(-1)  # T-major: every a0 of the shortest T, then the next T
        if flat.any():
            k = int(np.argmax(flat))
            firsts.append(k)
            assert bool(ok[b]) and int(mode[b]) == pl.FOLLOW
            assert float(T[b]) == float(Ts[b, k // 4]), (b, k)
        else:
            assert not bool(ok[b]) and int(mode[b]) == pl.BRAKE
    slots = {(k // 4) % pl.DURATIONS_PER_CHECK for k in firsts}
    assert slots == set(range(pl.DURATIONS_PER_CHECK)), slots  # both slots of a group won
    assert len(firsts) < n  # and some searches found none
    # A winner after the first group (with 3 durations: in the last group, whose second
    # duration does not exist).
    assert any(k >= 4 * pl.DURATIONS_PER_CHECK for k in firsts)


def test_search_checks_the_candidates_in_order_and_takes_the_first_admissible():
    """The plan's search (laws in groups per iteration of a while loop, stopping at the first
    admissible one) gives the law of the exhaustive rule: every candidate checked, the
    shortest admissible ``T`` first, then the earlier ``a0``; its starting limits, given or
    evaluated inside, give the same plan; the new line's first step with them equals the step
    that evaluates them."""
    e = jnp.array([1.85, 0.55, 0.4]) - SP
    e = e / jnp.linalg.norm(e)
    chosen = []
    for fn, dist, speed in SEARCH_CASES:
        r, v = SP + dist * e, speed * e
        lim = pl.search_limits(fn, r, v, SP)
        lo0, hi0 = fn(r, -e, v)  # along the line, towards the SP
        np.testing.assert_allclose([lim.lo0, lim.hi0], [lo0, hi0], rtol=1e-12)
        np.testing.assert_allclose(lim.a_mid, fn(0.5 * (r + SP), -e, v)[1], rtol=1e-12)
        got, ok = pl.line_plan_checked(fn, r, v, SP, 0.0, limits=lim)
        want, ok_want = pl.line_plan_checked(fn, r, v, SP, 0.0)
        assert bool(ok) == bool(ok_want)
        for f in dataclasses.fields(want):
            a, b = getattr(got, f.name), getattr(want, f.name)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f.name)
        # The exhaustive rule, every candidate checked: (a0, T) grid, T-major first admissible.
        base, a0s, Ts, check = pl._search(fn, r, v, SP, 0.0, 10, 16, 0, 1, None)
        oks = np.array([[bool(check(a, T)[0]) for T in Ts] for a in a0s])  # (4, 10)
        if oks.any():
            j, i = np.argwhere(oks.T)[0]  # shortest T, then the earlier a0
            c = check(a0s[i], Ts[j])[1]
            np.testing.assert_allclose(np.asarray(got.coeffs), np.asarray(c), rtol=1e-13)
            np.testing.assert_allclose(float(got.T), float(Ts[j]), rtol=1e-15)
            assert int(got.mode) == pl.FOLLOW and bool(ok)
            chosen.append(int(j * 4 + i))
        else:
            assert int(got.mode) == pl.BRAKE and not bool(ok)
            chosen.append(None)
        # The first step of the new line: the search's starting limits are its limits.
        kw = dict(resolution=0.05, kp=100.0, kd=20.0, max_replans=3)
        given = pl.line_advance(got, r, v, 0.0, SP, fn, limits=(lim.lo0, lim.hi0), **kw)
        inside = pl.line_advance(got, r, v, 0.0, SP, fn, **kw)
        for a, b in zip(jax.tree.leaves(given), jax.tree.leaves(inside), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The paper's law; a later candidate; none.
    assert chosen[0] == 0 and chosen[1] not in (0, None) and chosen[2] is None, chosen


def test_plan_gradient_goes_through_the_search():
    """``jax.grad`` through the while loop of the search (its inputs stopped): the chosen
    law's polynomial depends on the limits' parameter (its ``a0`` and ``T``) as central
    differences say, where the chosen candidate does not change."""
    e = jnp.array([1.85, 0.55, 0.4]) - SP
    e = e / jnp.linalg.norm(e)
    r, v = SP + 1.0 * e, -0.3 * e

    def f(k):
        plan, _ = pl.line_plan_checked(_linear(-4.0, 4.0, k), r, v, SP, 0.0)
        return plan.coeffs[2] + plan.T

    g = float(jax.grad(f)(1.0))
    h = 1e-6
    fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
    assert abs(fd) > 1e-3, fd
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_fig8_both_limit_sets_on_the_2_2_m_start(paper):
    """Fig. 8 with both limit sets (README block): from 2.2 m the tension-only limits (the
    previous method) brake, pass the SP by about the paper's 0.7 m and come back, with an
    admissible acceleration all along the line; with the actuator rows the first part of the
    line has none (the start is outside the frame), and the table says so."""
    from jaxcable.report.comparison import fig8_line

    e = jnp.array([1.85, 0.55, 0.4]) - SP
    e = e / jnp.linalg.norm(e)
    out = {
        act: fig8_line(
            line_rollout(
                paper, SP + 2.2 * e, -0.64 * e, SP, 2, Settings(duration=3.0, actuator=act)
            )
        )
        for act in (False, True)
    }
    ten, act = out[False], out[True]
    assert ten["scenario"] == 3 and 0.6 < ten["stop"] < 0.75
    assert ten["infeasible_steps"] == 0
    assert act["infeasible_steps"] > 100 and act["infeasible_from"] == pytest.approx(2.2)
    assert act["infeasible_to"] > 1.5


# ------------------------------------------------------------------ the rollout


def test_paper_case_meets_the_quality_bar(paper_run):
    robot, case, settings, traj, s = paper_run
    assert bool(s.reached_sp) and bool(s.clean)
    assert float(s.final_position_error_m) < 5e-3 and float(s.final_speed_m_s) < 1e-2
    assert float(s.min_live_tension_N) >= 5.0 - 0.5
    # The motors were never asked for more than they can give (the demand, before any clip),
    # and no commanded tension missed its force.
    assert float(s.max_torque_demand_Nm) <= 2.0 and int(s.torque_saturated_steps) == 0
    assert float(s.torque_excess_Nm) == 0.0 and float(s.tension_shortfall_N) < 1e-9
    assert not bool(s.limits_violated) and int(s.plant_tension_violations) == 0
    assert float(s.lcp_residual) < 1e-12 and int(s.retightenings) == 0
    assert 0.03 < float(s.connecting_path_s) < 0.08  # the paper: 0.051-0.058 s
    # All three coordinates reach the SP together (the paper, Fig. 11): the end effector stays
    # on the straight line, so every coordinate's remaining offset shrinks in proportion.
    r = np.asarray(traj.r)[np.asarray(traj.phase) == jc.Phase.LINE]
    d = (np.asarray(SP) - r[0]) / np.linalg.norm(np.asarray(SP) - r[0])
    off = (r - r[0]) - ((r - r[0]) @ d)[:, None] * d[None, :]
    assert np.linalg.norm(off, axis=1).max() < 5e-3


def test_metrics_are_taken_where_the_strategy_ends(paper_run):
    robot, case, settings, traj, s = paper_run
    t, r, v = np.asarray(traj.t), np.asarray(traj.r), np.asarray(traj.v)
    phase = np.asarray(traj.phase)
    # The strategy ends when the line hands over to the hold: the error there, not after the
    # hold's PD has pulled the end effector in.
    end = np.flatnonzero(phase == jc.Phase.HOLD)[0]
    err = np.linalg.norm(r[end] - np.asarray(SP))
    np.testing.assert_allclose(float(s.final_position_error_m), err, rtol=1e-12)
    assert float(s.hold_position_error_m) < 1e-6 < err  # the hold's own result, apart
    np.testing.assert_allclose(float(s.strategy_time_s), t[end] - 1e-3 - 0.5, atol=1e-9)
    # Recovery time: the first time after which the end effector stays within 5 mm and
    # 1 cm/s of the SP, recomputed from the time series.
    inside = (np.linalg.norm(r - np.asarray(SP), axis=1) < 5e-3) & (
        np.linalg.norm(v, axis=1) < 1e-2
    )
    first = np.flatnonzero(~inside)[-1] + 1
    np.testing.assert_allclose(float(s.recovery_time_s), t[first] - 0.5, atol=1e-9)
    assert float(s.recovery_time_s) < float(s.strategy_time_s)  # within 5 mm before the law ends


def _case(name, *sets):
    return load_case(SWEEPS / f"{name}.toml", list(sets))


def test_torque_saturation_is_counted_and_sized():
    loaded = _case("paper_case_cmin_1.1")
    traj, s = sim(loaded.robot, loaded.case, loaded.settings)
    assert int(s.torque_saturated_steps) > 100 and bool(s.limits_violated) and not bool(s.clean)
    # The demand before the clip is reported: beyond the -1.1 N m the motors can give.
    assert float(s.max_torque_demand_Nm) > 1.5
    np.testing.assert_allclose(
        float(s.torque_excess_Nm), float(s.max_torque_demand_Nm) - 1.1, rtol=1e-9
    )
    # The count matches the time series: line steps where a live motor sits at a torque bound
    # (the clip), less the few whose excess was within the tolerance (1 % of 3.1 N m). On the
    # connecting path the LP's optimum sits on the bound by design (its torque rows are
    # active): at the bound, not beyond it, so not counted.
    c, phase = np.asarray(traj.c), np.asarray(traj.phase)
    live = np.array([0, 1, 3])
    at_bound = ((np.abs(c[:, live] + 1.1) < 1e-12) | (np.abs(c[:, live] - 2.0) < 1e-12)).any(1)
    on_line = int(at_bound[phase == jc.Phase.LINE].sum())
    assert 0 <= on_line - int(s.torque_saturated_steps) <= 5
    assert int(s.torque_saturated_steps) == int(s.torque_saturated_steps_line)
    assert at_bound[phase == jc.Phase.CONNECTING].any()


def test_tension_clipping_is_counted_and_its_shortfall_sized():
    runs = {}
    for tau_max in (32, 37):
        loaded = _case(f"paper_case_taumax_{tau_max}")
        runs[tau_max] = sim(loaded.robot, loaded.case, loaded.settings)[1]
    s32, s37 = runs[32], runs[37]
    # tau_max = 32 N: the commanded tensions are clipped hard, tens of newtons of force missed.
    assert int(s32.tension_clipped_steps) > 100 and float(s32.tension_shortfall_N) > 10
    assert bool(s32.limits_violated) and not bool(s32.clean)
    # tau_max = 37 N: clipped on ~200 steps, but by mN: counted and sized, below the 0.5 N bar.
    assert int(s37.tension_clipped_steps) > 100
    assert 0 < float(s37.tension_shortfall_N) < 0.5 and bool(s37.clean)


def test_connecting_path_timeout_is_flagged():
    loaded = _case("paper_case", "strategy.max_connect_s=0.01")
    s = sim(loaded.robot, loaded.case, loaded.settings)[1]
    assert bool(s.connect_timeout) and not bool(s.clean)
    np.testing.assert_allclose(float(s.connecting_path_s), 0.01, atol=1.5e-3)
    s = sim(*_paper_args())[1]
    assert not bool(s.connect_timeout)


def _paper_args():
    loaded = _case("paper_case")
    return loaded.robot, loaded.case, loaded.settings


def test_replan_budget_exhausted_stops_the_strategy():
    loaded = _case("paper_case_cmin_1.1")
    s = sim(loaded.robot, loaded.case, loaded.settings)[1]
    assert int(s.scenario) == pl.Scenario.OVERSHOOT_AND_RETURN and int(s.replans) >= 1
    loaded = _case("paper_case_cmin_1.1", "strategy.max_replans=0")
    traj, s = sim(loaded.robot, loaded.case, loaded.settings)
    assert bool(s.replan_exhausted) and not bool(s.reached_sp) and not bool(s.clean)
    # The defined safe behaviour: stop where the budget ran out and hold there, not brake (or
    # accelerate away) for ever.
    phase, r = np.asarray(traj.phase), np.asarray(traj.r)
    hold = phase == jc.Phase.HOLD
    assert hold.any() and np.linalg.norm(r[-1] - r[np.flatnonzero(hold)[0]]) < 0.05
    assert float(s.hold_position_error_m) > 0.1 and float(s.hold_speed_m_s) < 1e-2


def test_plant_warm_start_equals_the_enumeration(paper):
    from jaxcable.recovery.plant import plant_tensions_warm

    rng = np.random.default_rng(4)

    @jax.jit  # (one program: eagerly, each operation compiles and dispatches on its own)
    def solve(r, v, c, alive, prev):
        st, l0 = rest_state(paper, r, v)
        exact, taut = plant_tensions(paper, st, c, l0, alive, 200.0)
        guessed = plant_tensions_warm(paper, st, c, l0, alive, 200.0, prev)
        own = plant_tensions_warm(paper, st, c, l0, alive, 200.0, taut)
        return exact, taut, guessed, own

    agree = changed = 0
    for _ in range(80):
        r = rng.uniform([0.3, 0.3, -0.2], [2.1, 1.3, 0.7])
        v = rng.normal(size=3) * 0.8
        c = jnp.asarray(rng.uniform(-2.0, 0.6, size=4))
        alive = jnp.asarray((np.arange(4) != rng.integers(0, 5)).astype(float))
        prev = jnp.asarray(rng.integers(0, 2, size=4).astype(float))
        exact, taut, guessed, own = solve(jnp.asarray(r), jnp.asarray(v), c, alive, prev)
        tau, taut_w, ok, res = guessed
        if bool(ok):  # the guessed set is the solution: the same tensions
            np.testing.assert_allclose(tau, exact, atol=1e-9)
            np.testing.assert_array_equal(np.asarray(taut_w) > 0, np.asarray(exact) > 0)
            agree += 1
        else:  # ... or it is refused (and the rollout enumerates)
            assert float(res) > 0 and not np.allclose(np.asarray(taut_w), np.asarray(taut))
            changed += 1
        tau, _, ok, res = own
        assert bool(ok) and float(res) < 1e-12  # the solution's own set is always accepted
        np.testing.assert_allclose(tau, exact, atol=1e-9)
    assert agree >= 10 and changed >= 10


def test_nominal_steps_of_a_batch_skip_the_strategy_with_the_same_summaries(paper):
    """Before the first failure of a batch, a rollout without time series runs only the
    sensing and the prescribed motion (``_nominal_step``); with time series, every stage runs
    at every step. The summaries are bitwise equal: on the steps before 0.15 s the whole
    batch takes the short step, then each sample its own phase (two still nominal for a
    while, in the full step)."""
    from jaxcable.recovery.rollout import rollout

    cases = jc.FailureCase(
        r_fail=jnp.array([[1.85, 0.55, 0.4], [1.2, 0.8, 0.35], [0.9, 0.5, 0.45]]),
        v_fail=jnp.array([[-0.5, 0.4, 0.0], [0.3, -0.2, 0.1], [0.0, 0.6, -0.2]]),
        t_fail=jnp.array([0.5, 0.15, 0.3]),
        sp=jnp.broadcast_to(SP, (3, 3)),
        broken=jnp.array([2, 2, 0]),
    )
    traj, full = rollout(paper, cases, record=True)
    _, short = rollout(paper, cases)
    assert traj.phase.shape == (3, 2000) and (np.asarray(traj.phase[:, 149]) == 0).all()
    for name, value in full._asdict().items():
        np.testing.assert_array_equal(np.asarray(getattr(short, name)), value, err_msg=name)
    assert np.asarray(full.reached_sp).any()  # a real recovery, not three failed ones


@pytest.fixture(scope="module")
def recovery():
    from jaxcable.report.figures import recovery_results

    return recovery_results(SWEEPS)


@pytest.mark.slow
def test_variants_reach_the_sp_and_stricter_cmin_connects_longer(recovery):
    runs, _ = recovery
    for name, (s, _) in runs.items():
        assert s["reached_sp"], name
        assert s["min_live_tension_N"] >= 5.0 - 0.5, name
        assert s["plant_tension_violations"] == 0, name
    assert runs["cmin_1.1"][0]["connecting_path_s"] > runs["cmin_1.4"][0]["connecting_path_s"]
    # Honest flags: the c_min variants cannot respect their limits on the first part of the
    # line (notes: 0.2-0.7 m without any admissible acceleration), and say so.
    for name in ("cmin_1.1", "cmin_1.4"):
        s = runs[name][0]
        assert s["limits_violated"] and s["line_infeasible_steps"] > 0, name
        assert s["torque_saturated_steps"] > 0 and not s["clean"], name
    assert runs["paper_case"][0]["clean"] and runs["taumax_37"][0]["clean"]
    assert not runs["taumax_32"][0]["clean"]


@pytest.mark.slow
def test_readme_recovery_comparison_matches(recovery):
    from jaxcable.report.comparison import recovery_markdown
    from jaxcable.report.figures import RECOVERY_BLOCK, replace_block

    runs, fig8 = recovery
    block = recovery_markdown(runs, fig8)
    readme = (ROOT / "README.md").read_text()
    assert replace_block(readme, block, RECOVERY_BLOCK) == readme, "run `jaxcable figures`"
    for name in (
        "fig8_motion_laws",
        "fig9_xy",
        "fig10_3d",
        "fig11_coordinates",
        "fig12_tensions",
        "fig13_torques",
        "fig14_taumax",
        "fig15_cmin",
    ):
        assert (ROOT / "figures" / f"{name}.png").stat().st_size > 20_000, name


# ------------------------------------------------------------------ files and CLI


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"robot": {"broken": 0}}, "broken"),
        ({"safe_pose": {"position": [2.3, 1.5, 0.3]}}, "not in the residual static workspace"),
        ({"safe_pose": {"position": [3.3, 1.5, 0.3]}}, "outside the frame"),
        ({"safe_pose": {"height": 0.3}}, "exactly one of position"),
        ({"strategy": {"connecting": "qp"}}, "connecting"),
        ({"strategy": {"speed": 1}}, "unknown key(s) ['speed']"),
        ({"failure": {"time": -1.0}}, "non-negative"),
        ({"simulation": {"substeps": 0}}, "substeps"),
    ],
)
def test_bad_case_files(tmp_path, change, fragment):
    import tomllib

    data = tomllib.loads((SWEEPS / "paper_case.toml").read_text())
    for table, values in change.items():
        data[table] = {**data[table], **values}
    data["robot"]["file"] = str(SWEEPS / "robots" / "paper.toml")
    from jaxcable.io import case_from_dict

    with pytest.raises(ConfigError) as info:
        case_from_dict(data, "bad_case.toml")
    assert "bad_case.toml" in str(info.value) and fragment in str(info.value), str(info.value)


def test_barycentre_safe_pose_from_the_file(tmp_path):
    import re

    text = re.sub(
        r"(?m)^position = \[0.55, 0.6, 0.3\].*$",
        "height = 0.3",
        (SWEEPS / "paper_case.toml").read_text(),
    )
    assert "height = 0.3" in text
    path = tmp_path / "c.toml"
    path.write_text(
        text.replace('file = "robots/paper.toml"', f'file = "{SWEEPS / "robots" / "paper.toml"}"')
    )
    _loaded = load_case(path)
    case, info = _loaded.case, _loaded.info
    np.testing.assert_allclose(np.asarray(case.sp)[:2], [0.80, 0.53], atol=0.01)
    assert "barycentre" in info["sp_source"]


def test_cli_simulate_summary_json_and_store(tmp_path, capsys):
    out = tmp_path / "run.zarr"
    assert main(["simulate", "sweeps/paper_case.toml", "--summary-json", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in (
        "reached_sp",
        "clean",
        "final_position_error_m",
        "final_speed_m_s",
        "connecting_path_s",
        "recovery_time_s",
        "min_live_tension_N",
        "max_torque_demand_Nm",
        "limits_violated",
    ):
        assert key in summary
    assert summary["reached_sp"] is True
    import xarray as xr

    ds = xr.open_dataset(out, engine="zarr", consolidated=False)
    assert ds.tension.dims == ("time", "cable") and ds.sizes["time"] == 2000
    assert decode_attr(ds.attrs, "summary")["reached_sp"] is True
    # The failure is in the store, not only in the case text; booleans are booleans.
    np.testing.assert_allclose(ds.sp.values, [0.55, 0.6, 0.3])
    np.testing.assert_allclose(ds.r_fail.values, [1.85, 0.55, 0.4])
    assert int(ds.broken) == 3 and float(ds.t_fail) == 0.5 and ds.taut.dtype == bool
    import warnings

    with warnings.catch_warnings():  # consolidated: the default open gives no warning
        warnings.simplefilter("error")
        plain = xr.open_dataset(out, engine="zarr").load()
    plain.to_netcdf(tmp_path / "r.nc")  # netCDF holds it (attributes as JSON strings)
    back = xr.open_dataset(tmp_path / "r.nc").load()
    np.testing.assert_allclose(back.tension.values, plain.tension.values)
    assert main(["simulate", "sweeps/paper_case.toml", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
