"""The verdict (issue 14): the rollout step as named stages, each tested alone; one metrics
table; metrics per phase; one tolerance policy; the state simulated is the state stored; the
audit's findings on ``sweeps/failure_study_small.toml``, each with a test that fails on 0.2's
behaviour."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
import jaxcable.recovery
from jaxcable.design.objectives import soft_clean
from jaxcable.io.study_file import load_study
from jaxcable.recovery import metrics as mt
from jaxcable.recovery import rollout as ro
from jaxcable.recovery.connecting import Connect, connect_iterative
from jaxcable.recovery.planner import LineStep, line_plan
from jaxcable.recovery.plant import rest_state
from jaxcable.recovery.types import Phase, planning_settings
from jaxcable.runs.programs import store_for_cache

ROOT = Path(__file__).resolve().parent.parent
SWEEPS = ROOT / "sweeps"


@pytest.fixture(scope="module")
def case_file():
    return jc.load_case(SWEEPS / "paper_case.toml")


def _ctx(cf, t, settings=None):
    return ro.StepContext(cf.robot, settings or cf.settings, jnp.asarray(t), 1e-3, 1)


def _line_setup(cf, t=0.6):
    """A sample on the line: its carry, sensed state, transition and line step."""
    robot, case = cf.robot, cf.case
    carry, l0 = ro._init(robot, case, cf.settings)
    r = case.sp + jnp.asarray([0.3, 0.05, 0.0])  # in the residual workspace
    v = 0.3 * (case.sp - r) / jnp.linalg.norm(case.sp - r)  # along the line: no lateral term
    line = line_plan(r, v, case.sp, jnp.asarray(t), jnp.asarray(1.0))
    sensed = ro.Sensed(
        r, v, jnp.asarray(Phase.LINE), jnp.asarray(0.0), False, False, False, case.sp
    )
    lo = LineStep(
        line, jnp.asarray(0.0), False, jnp.asarray(-5.0), jnp.asarray(5.0), False, False, False
    )
    carry = carry._replace(phase=jnp.asarray(Phase.LINE), line=line)
    tr = ro.transition(_ctx(cf, t), carry, sensed, lo)
    cn = Connect(jnp.zeros(3), jnp.zeros(4), True, jnp.asarray(0.0), False)
    return carry, l0, sensed, tr, lo, cn


def _plant_out(cf, taus, tauts, retight=False):
    st, _ = rest_state(cf.robot, cf.case.sp, jnp.zeros(3))
    return ro.PlantOut(
        st,
        jnp.ones(4),
        jnp.asarray(taus),
        jnp.asarray(tauts),
        jnp.asarray(retight),
        jnp.asarray(0.0),
    )


# ------------------------------------------------------------------------------ the stages


def test_phase_table():
    assert [int(ro.phase_bucket(p)) for p in Phase] == [0, 0, 1, 2]
    assert mt.PHASE_NAMES == ("connect", "line", "hold")


def test_stage_command_a_clip_gives_a_shortfall(case_file):
    carry, l0, sensed, tr, lo, cn = _line_setup(case_file)
    cmd_fn = jax.jit(lambda a: ro.command(_ctx(case_file, 0.6), case_file.case, sensed, tr, a, cn))
    ok = cmd_fn(0.5)
    assert not bool(ok.clipped) and float(ok.shortfall) < 1e-9
    hard = cmd_fn(400.0)  # 400 m/s^2 along the line: far beyond what 50 N cables give
    assert bool(hard.clipped) and float(hard.shortfall) > 10.0
    assert float(hard.short_sq) == pytest.approx(float(hard.shortfall) ** 2)
    # The broken cable's motor is not driven after the failure.
    assert not bool(hard.live_motor[2]) and float(hard.c[2]) == 0.0


def test_stage_metrics_count_a_saturating_demand_in_its_phase(case_file):
    cf = case_file
    carry, l0, sensed, tr, lo, cn = _line_setup(cf)
    ctx = _ctx(cf, 0.6)
    cmd = ro.command(ctx, cf.case, sensed, tr, jnp.asarray(0.5), cn)
    taus = jnp.tile(jnp.asarray([20.0, 20.0, 0.0, 20.0]), (4, 1))
    pl = _plant_out(cf, taus, jnp.tile(jnp.asarray([1.0, 1.0, 0.0, 1.0]), (4, 1)))
    update = jax.jit(
        lambda cm: mt.unpack(ro.update_metrics(ctx, cf.case, carry, tr, lo, cn, cm, pl)[0])
    )
    tol = float(cf.settings.limit_tol) * 4.0  # c_max - c_min = 4 N m
    for excess, counted in ((0.5 * tol, 0), (2.0 * tol, 1)):
        beyond = cmd.beyond.at[0].set(excess)
        acc = update(cmd._replace(beyond=beyond))
        assert list(np.asarray(acc["torque_saturated_steps"])) == [0, counted, 0]
        assert float(acc["torque_excess_Nm"][1]) == pytest.approx(excess)  # sized raw
    # Before the failure nothing is judged.
    early = ro.update_metrics(
        _ctx(cf, 0.1),
        cf.case,
        carry,
        tr,
        lo,
        cn,
        cmd._replace(beyond=cmd.beyond.at[0].set(1.0)),
        pl,
    )[0]
    assert int(mt.unpack(early)["torque_saturated_steps"].sum()) == 0


def test_limit_excess_has_finite_derivatives_wrt_the_actuator_limits(case_file):
    """The signed limit excess (the clean-share surrogate's input) w.r.t. the torque limits,
    with the broken cable's motor out of it: forward mode against central differences. Its
    first version divided the dead motor's -inf by c_max - c_min, and every derivative w.r.t.
    c_min, c_max was NaN (the actuator tuning on the surrogate stopped at its start)."""
    cf = case_file
    carry, l0, sensed, tr, lo, cn = _line_setup(cf)
    ctx = _ctx(cf, 0.6)
    cmd = ro.command(ctx, cf.case, sensed, tr, jnp.asarray(0.5), cn)
    cmd = cmd._replace(beyond=cmd.beyond.at[0].set(0.3))  # cable 1's demand beyond its limit
    taus = jnp.tile(jnp.asarray([20.0, 20.0, 0.0, 20.0]), (4, 1))
    pl = _plant_out(cf, taus, jnp.tile(jnp.asarray([1.0, 1.0, 0.0, 1.0]), (4, 1)))

    def excess(c):  # c = (c_min, c_max) of every motor
        robot = cf.robot.replace(c_min=jnp.full(4, c[0]), c_max=jnp.full(4, c[1]))
        out = ro.observe(ctx._replace(robot=robot), cf.case, tr, lo, cn, cmd, pl, False)
        return out["limit_excess"]

    c0 = jnp.asarray([-2.0, 2.0])
    value, jac = excess(c0), jax.jacfwd(excess)(c0)
    assert float(value) > 0 and np.all(np.isfinite(np.asarray(jac)))
    h = 1e-6
    fd = [(excess(c0 + h * e) - excess(c0 - h * e)) / (2 * h) for e in jnp.eye(2)]
    assert np.abs(fd).max() > 1e-3  # the excess is a share of c_max - c_min: it moves
    np.testing.assert_allclose(np.asarray(jac), np.asarray(fd), rtol=1e-6)


def test_stage_metrics_count_one_substep_of_slack_and_a_retightening_peak(case_file):
    """0.2 hid a one-substep slack in the re-tightening window (it reset on the step's own
    re-tightening) and never counted re-tightening peaks above tau_max."""
    cf = case_file
    carry, l0, sensed, tr, lo, cn = _line_setup(cf)
    ctx = _ctx(cf, 0.6)
    cmd = ro.command(ctx, cf.case, sensed, tr, jnp.asarray(0.5), cn)
    taus = jnp.tile(jnp.asarray([20.0, 20.0, 0.0, 20.0]), (4, 1))
    tauts = jnp.tile(jnp.asarray([1.0, 1.0, 0.0, 1.0]), (4, 1))
    slack = ro.PlantOut(*_plant_out(cf, taus.at[1, 0].set(0.0), tauts.at[1, 0].set(0.0), True))
    acc, since = ro.update_metrics(ctx, cf.case, carry, tr, lo, cn, cmd, slack)
    acc = mt.unpack(acc)  # the carry packs rows by group
    assert int(since) == 0 and int(acc["retightenings"][1]) == 1
    assert int(acc["slack_steps"][1]) == 1 and int(acc["plant_tension_violations"][1]) == 1
    peak = _plant_out(cf, taus.at[3, 1].set(60.0), tauts, True)
    acc = mt.unpack(ro.update_metrics(ctx, cf.case, carry, tr, lo, cn, cmd, peak)[0])
    assert int(acc["plant_tension_violations"][1]) == 1
    assert float(acc["retightening_peak_N"][1]) == 60.0
    # Within the tolerance (0.45 N on 45 N of range): no violation.
    near = _plant_out(cf, taus.at[3, 1].set(50.3), tauts)
    acc = mt.unpack(ro.update_metrics(ctx, cf.case, carry, tr, lo, cn, cmd, near)[0])
    assert int(acc["plant_tension_violations"].sum()) == 0


def test_stage_plant_prescribes_the_nominal_motion_before_the_failure(case_file):
    cf = case_file
    robot, settings = cf.robot, cf.settings
    c = cf.case
    cases = ro._BatchLast(
        *(jnp.asarray(x)[..., None] for x in (c.r_fail, c.v_fail, c.t_fail, c.sp, c.broken))
    )
    carry0, l0 = jax.vmap(lambda c: ro._init(robot, c, settings), in_axes=-1, out_axes=-1)(cases)
    cmd = ro.Command(jnp.zeros((3, 1)), jnp.full((4, 1), -1.9), jnp.ones((4, 1)), *[None] * 7)
    t = 0.2
    out = ro.plant_substeps(_ctx(cf, t), cases, l0, carry0, cmd)
    want = cf.case.r_fail + cf.case.v_fail * (t + 1e-3 - cf.case.t_fail)
    np.testing.assert_allclose(out.state.r[:, 0], want, atol=1e-12)


# ------------------------------------------------------------------------------ the table


def test_summary_store_and_docs_are_made_from_the_table():
    assert jc.recovery.Summary._fields == mt.SUMMARY_FIELDS
    names = [m.name for m in mt.METRICS]
    assert set(names) <= set(mt.SUMMARY_FIELDS)
    variables = mt.store_variables()
    for name in mt.SUMMARY_FIELDS:
        row = mt.metric(name)
        dtype, fill, attrs = variables[name]
        assert (
            dtype
            == {"bool": np.dtype(bool), "int": np.dtype(np.int32), "float": np.dtype(float)}[
                row.dtype
            ]
        )
        assert attrs["units"] == row.units and attrs["long_name"] == row.definition
    # A count that does not end in _steps is still an integer (0.2 guessed from the name).
    assert variables["retightenings"][0] == np.int32
    assert variables["first_violation_phase"][0] == np.int32
    docs = (ROOT / "docs" / "recovery.md").read_text()
    assert mt.docs_table() in docs, "docs/recovery.md: paste jaxcable.recovery.metrics.docs_table()"


def test_phased_rows_expand_and_the_strategy_is_connect_and_line():
    acc = mt.unpack(mt.init_accumulators(jnp.float64))
    acc["torque_saturated_steps"] = jnp.asarray([2, 3, 7], jnp.int32)
    acc["torque_excess_Nm"] = jnp.asarray([0.1, 0.3, 9.0])
    acc["min_live_tension_N"] = jnp.asarray([6.0, jnp.inf, 4.0])
    final = {m.name: jnp.asarray(0) for m in mt.METRICS if m.reduce == "final"}
    s = mt.summary_from(acc, final)
    assert int(s.torque_saturated_steps) == 5 and int(s.torque_saturated_steps_hold) == 7
    assert float(s.torque_excess_Nm) == pytest.approx(0.3)
    assert np.isnan(float(s.min_live_tension_N_line)) and float(s.min_live_tension_N) == 6.0


# ------------------------------------------------------------------------------ the audit


@pytest.fixture(scope="module")
def small():
    return load_study(SWEEPS / "failure_study_small.toml").spec


def _run(spec, planning, idx, **settings):
    """The states ``idx`` of the small study in a batch of 16 (padded with the last), the
    variant as data as in the study, through the session's program store as a study runs its
    chunks (:func:`jaxcable.runs.programs.store_for_cache`; the store equals
    ``simulate_batch`` bitwise, tests/test_programs.py): every run here shares one program,
    a chunk's (16 states; tests/test_programs.py compiles the same one)."""
    idx = np.asarray(idx)
    padded = np.concatenate([idx, np.repeat(idx[-1:], 16 - len(idx))])
    cases = spec.states.take(padded).cases(jnp.float64)
    st = planning_settings(spec.settings, planning, among=spec.planning)
    st = dataclasses.replace(st, **settings)
    s = store_for_cache().simulate_batch(spec.robot, cases, st)
    return jax.tree_util.tree_map(lambda x: x[: len(idx)], s), cases, st


def test_iterative_fallback_within_the_limits_is_no_violation(small):
    """0.2: states 2, 12, 15, 18, 24, 39 of the small study were flagged with nothing
    violated (the fallback counted as connect_failed_steps)."""
    s, _, _ = _run(small, "iterative", [2, 12, 15, 18, 24, 39])
    assert np.all(np.asarray(s.connect_fallback_steps) > 0)
    assert np.all(np.asarray(s.connect_failed_steps) == 0)
    assert np.all(np.asarray(s.clean)), np.asarray(s.first_violation_phase)


def test_connect_iterative_fallback_is_ok_and_within_the_limits(small):
    """Where no rotation passes, the fallback force meets the tension and torque limits."""
    robot = small.robot
    cases = small.states.cases(jnp.float64)
    # (Jitted: an eager vmap compiles each of its ~160 operations on its own.)
    out = jax.jit(jax.vmap(lambda r, v, sp, b: connect_iterative(robot, r, v, sp, b)))(
        cases.r_fail, cases.v_fail, cases.sp, cases.broken
    )
    fb = np.asarray(out.fallback & out.ok)
    assert fb.sum() >= 1
    idx = np.flatnonzero(fb)
    r, v = np.asarray(cases.r_fail)[idx], np.asarray(cases.v_fail)[idx]
    tau = np.asarray(out.tau)[idx]
    live = np.arange(4)[None, :] != np.asarray(cases.broken)[idx, None]
    assert np.all(tau[live] >= robot.tau_min[0] - 1e-6) and np.all(tau[live] <= 50 + 1e-6)
    rdd = np.asarray(out.force)[idx] / float(robot.mass)  # m r'' = f (weight included)
    c = np.asarray(jax.vmap(lambda *a: jc.kinematics.motor_torques(robot, *a))(r, v, rdd, tau))
    assert np.all(c[live] >= float(robot.c_min[0]) - 1e-6), c[live].min()


def test_the_hold_is_not_the_strategy_and_unfinished_is_said(small):
    """0.2: state 26's 937 saturated steps were all in the hold after replan_exhausted, and
    states 32, 33, 44, 45 were 'not reached' with nothing to say the run ended first."""
    s, _, _ = _run(small, "actuator", [26, 32, 33, 44, 45, 0])
    sat_hold = np.asarray(s.torque_saturated_steps_hold)
    assert sat_hold[0] > 0 and bool(s.replan_exhausted[0])
    assert int(s.torque_saturated_steps[0]) == int(s.torque_saturated_steps_connect[0]) + int(
        s.torque_saturated_steps_line[0]
    )
    assert int(s.torque_saturated_steps[0]) < sat_hold[0]
    unfinished = np.asarray(s.strategy_unfinished)
    assert list(unfinished) == [False, True, True, True, True, False]
    assert not np.any(np.asarray(s.reached_sp)[1:5])
    assert np.all(np.isnan(np.asarray(s.final_position_error_m)[1:5]))


def test_the_state_simulated_is_the_state_stored(small):
    """0.2: state 25 failed 84.5 mm and 0.31 m/s away from its stored r_fail / v_fail (the
    nominal phase started outside the workspace and its clipped commands moved it)."""
    spec = small
    cases = spec.states.take(np.asarray([25, 11])).cases(jnp.float64)
    # (One state at a time: the paper case's compiled rollout, the same settings and robot.)
    settings = planning_settings(spec.settings, "actuator")
    for b in range(2):
        case = jax.tree_util.tree_map(lambda x, b=b: x[b], cases)
        traj, _ = jc.simulate(spec.robot, case, settings)
        k = int(round(float(case.t_fail) * 1000)) - 1  # the sample at t = t_fail
        assert float(traj.t[k]) == pytest.approx(float(case.t_fail))
        np.testing.assert_allclose(traj.r[k], case.r_fail, atol=1e-6)
        np.testing.assert_allclose(traj.v[k], case.v_fail, atol=1e-6)


def test_one_tolerance_policy(small):
    """0.2 counted any torque excess over 1e-9 N m (states 8 and 20 of the actuator variant
    lost to 0.0002 and 0.008 N m) but tension shortfalls only above 0.5 N."""
    s, _, _ = _run(small, "actuator", [8, 20])
    assert np.all(np.asarray(s.clean))
    excess = np.asarray(s.torque_excess_Nm)
    assert np.all((excess > 0) & (excess < 0.04))  # sized raw, below 1 % of 4 N m
    strict, _, _ = _run(small, "actuator", [8, 20], limit_tol=0.0)  # a float leaf: same program
    assert np.all(np.asarray(strict.torque_saturated_steps) > 0)
    assert not np.any(np.asarray(strict.clean))


def test_planning_variant_as_data_is_checked_and_named():
    st = planning_settings(ro.DEFAULT_SETTINGS, "iterative", among=("actuator", "iterative"))
    assert int(st.variant) == 1 and st.variants == ("actuator", "iterative")
    assert st.planning == "iterative" and st.connect == "lp"  # static fields: among[0]'s
    static = planning_settings(ro.DEFAULT_SETTINGS, "iterative")
    assert static.variant is None and static.planning == "iterative"
    with pytest.raises(jc.InputError, match="not among"):
        planning_settings(ro.DEFAULT_SETTINGS, "iterative", among=("actuator",))
    with pytest.raises(jc.InputError, match="variant: expected an integer index"):
        dataclasses.replace(st, variant=np.int32(2))
    with pytest.raises(jc.InputError, match="variants: expected names"):
        dataclasses.replace(st, variants=("actuator", "previous"))


def test_safe_sqrt_is_exact_with_a_zero_derivative_at_zero():
    from jaxcable.model.vectors import safe_sqrt

    assert float(safe_sqrt(jnp.float64(0.0))) == 0.0 and float(safe_sqrt(jnp.float64(4.0))) == 2.0
    assert float(jax.grad(safe_sqrt)(jnp.float64(0.0))) == 0.0
    assert float(jax.grad(safe_sqrt)(jnp.float64(4.0))) == pytest.approx(0.25, rel=1e-15)
    # Reverse and forward mode under vmap: no NaN at zero.
    g = jax.vmap(jax.grad(lambda x: safe_sqrt(x * x)))(jnp.asarray([0.0, -3.0, 2.0]))
    np.testing.assert_array_equal(np.asarray(g), [0.0, -1.0, 1.0])


def test_limit_excess_is_positive_exactly_where_a_limit_is_violated(small):
    """``limit_excess`` (one signed number per phase) against the flags it summarises, and
    the design surrogate built on it (design.objectives.soft_clean): the clean flag as the
    temperature goes to 0, a value strictly between 0 and 1 for a violated state at 0.01."""
    for planning in ("no_actuator", "actuator"):
        s, _, _ = _run(small, planning, list(range(8)))
        e = np.asarray(s.limit_excess)
        by_flags = (
            (np.asarray(s.torque_saturated_steps) > 0)
            | (np.asarray(s.speed_saturated_steps) > 0)
            | (np.asarray(s.tension_shortfall_steps) > 0)
            | (np.asarray(s.plant_tension_violations) > 0)
        )
        np.testing.assert_array_equal(e > 0, by_flags)
        for ph in ("connect", "line"):
            np.testing.assert_array_equal(
                np.asarray(getattr(s, f"limit_excess_{ph}")) > 0,
                (np.asarray(getattr(s, f"torque_saturated_steps_{ph}")) > 0)
                | (np.asarray(getattr(s, f"speed_saturated_steps_{ph}")) > 0)
                | (np.asarray(getattr(s, f"tension_shortfall_steps_{ph}")) > 0)
                | (np.asarray(getattr(s, f"plant_tension_violations_{ph}")) > 0),
            )
        violated = (
            (e > 0)
            | (np.asarray(s.connect_failed_steps) > 0)
            | (np.asarray(s.line_infeasible_steps) > 0)
        )
        np.testing.assert_array_equal(violated, np.asarray(s.limits_violated))
        np.testing.assert_array_equal(
            np.asarray(soft_clean(s, 1e-12)), np.asarray(s.clean).astype(float)
        )
        if planning == "no_actuator":
            assert by_flags.sum() >= 2 and (~by_flags).sum() >= 1, e
            p = np.asarray(soft_clean(s, 0.01))
            assert np.all((p[by_flags] >= 0) & (p[by_flags] < 0.5)) and np.any(p > 0.5), p
