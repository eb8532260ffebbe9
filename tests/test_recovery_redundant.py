"""The recovery on robots with more than 4 cables (issue 17), on the 8-cable cube frame: one
cable broken recovers through the same batch-native rollout (the exact tension distribution and
connecting-path LP of :mod:`jaxcable.recovery.redundant` in place of the 3-live ones); two
broken, at once or the second during the recovery from the first, re-plan from the new live set
(the second half of this module)."""

import contextlib
import io
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from layouts import cube_robot

import jaxcable as jc
from jaxcable.errors import InputError
from jaxcable.limits.workspace import slice_barycentre, static_equilibrium
from jaxcable.recovery.types import Phase
from jaxcable.recovery.validate import check_case

#: tau_max = 40 N: the tensions closest to the middle of [5, 40] N ask the paper's motors for
#: ~0.9 N m; with 80 N (the limit tests' cube) the middle asks ~1.7 N m and the line saturates.
ROBOT = cube_robot(tau_max=40.0)
SETTINGS = jc.recovery.Settings(duration=2.0)
#: The shipped single-failure study of that robot, a few states of it (through the CLI).
CUBE8_SINGLE = Path(__file__).resolve().parent.parent / "sweeps" / "cube8_single.toml"
CLI_SET = ["states.count=24"]
#: Tension bound tolerance [N]: the plant's LCP tensions, not the commanded ones, are checked;
#: the stabilised constraint lets them pass a bound by rounding and one substep of feedback.
TENSION_TOL = 0.05


def _case(r, v, broken=0):
    # The dtypes of a study's states (``FailureStates.cases``); in the two-failure program's
    # form with no second failure (``_no_second``).
    return _no_second(
        jc.FailureCase(
            r_fail=jnp.asarray(r, jnp.float64),
            v_fail=jnp.asarray(v, jnp.float64),
            t_fail=jnp.asarray(0.5, jnp.float64),
            sp=jnp.array([1.0, 1.0, 1.0], jnp.float64),
            broken=jnp.asarray(broken, jnp.int32),
        )
    )


def _no_second(case):
    """A one-failure ``case`` for the two-failure program: ``broken2 = -1`` (no second
    failure, as a study mixing single and pair failures has). The single rollouts of this
    module all run that program (one 8-cable compilation, ~40 s, for both halves); the
    one-failure program runs in the study's batch, which the test below compares with them."""
    f = case.t_fail.dtype
    return jc.FailureCase(
        r_fail=case.r_fail,
        v_fail=case.v_fail,
        t_fail=case.t_fail,
        sp=case.sp,
        broken=case.broken,
        broken2=jnp.asarray(-1, jnp.int32),
        t_fail2=jnp.asarray(case.t_fail, f),
        sp2=jnp.asarray(case.sp, f),
    )


CASES = [
    _case([1.3, 1.0, 1.1], [0.3, -0.2, 0.1], 0),
    _case([0.7, 1.2, 0.9], [-0.2, 0.3, -0.1], 5),
]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """``jaxcable study sweeps/cube8_single.toml`` on 24 states: ``(spec, store, stdout lines)``
    and the study's settings for its one variant (as data, as the study rolls it out)."""
    return _cli_study(CUBE8_SINGLE, CLI_SET, tmp_path_factory.mktemp("cube8") / "c8.zarr")


def _cli_study(path, overrides, out):
    """``jaxcable study PATH --set ...`` in this process: ``(spec, settings of its one variant,
    store, stdout lines)``."""
    from jaxcable.cli import main
    from jaxcable.io.study_file import load_study
    from jaxcable.recovery.types import planning_settings

    buf = io.StringIO()
    args = ["study", str(path), "--out", str(out), "--no-progress"]
    with contextlib.redirect_stdout(buf):
        assert main(args + [a for kv in overrides for a in ("--set", kv)]) == 0
    spec = load_study(path, overrides).spec
    settings = planning_settings(spec.settings, "actuator", among=spec.planning)
    return spec, settings, out, buf.getvalue().splitlines()


@pytest.fixture(scope="module")
def single(study):
    # The study's robot and settings (the shipped cube8.toml: ROBOT's values, a test below):
    # the two-failure program with no second failure, as for the pairs below (one
    # compilation for these cases, the study's states and the pair cases).
    spec, settings, _, _ = study
    return [jax.device_get(jc.simulate(spec.robot, c, settings)) for c in CASES]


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


def test_eight_cables_batch_equals_single(study, single):
    """The study's batch (24 states, sharded over the devices: the one-failure program)
    against single rollouts of eight of its states in the two-failure program with no second
    failure (``broken2 = -1``, as a study mixing single and pair failures runs them), every
    metric: flags and counts exactly, values to 1e-7 relative (two programs: the masked
    limits are exact, the rounding differs). Batch = single within one program: the pair
    study's test below, and tests/test_studies.py for the 4-cable robot."""
    from jaxcable.io import open_study

    spec, settings, out, _ = study
    ds = open_study(out).load().isel(planning=0)
    cases = spec.states.cases()
    sim = np.flatnonzero(np.asarray(ds.simulated.values, bool))
    assert sim.size >= 16
    for i in sim[:8]:
        case = _no_second(jax.tree_util.tree_map(lambda x, i=i: x[i], cases))
        one = jax.device_get(jc.simulate(spec.robot, case, settings)[1])
        for name, value in one._asdict().items():
            got = ds[name].values[i]
            if np.asarray(value).dtype.kind == "f":
                np.testing.assert_allclose(
                    got, value, rtol=1e-7, atol=1e-9, equal_nan=True, err_msg=f"{i} {name}"
                )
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


def test_cube8_single_study_through_the_cli(study, tmp_path):
    """The shipped 8-cable robot and its single-failure study run through `jaxcable study`
    (a few states), and it prints the clean share per broken cable."""
    from jaxcable.io import open_study
    from jaxcable.io.study_file import load_study
    from jaxcable.report.figures import SURVIVABILITY_BLOCK, replace_block, survivability_figures

    _, _, out, lines = study
    ds = open_study(out).load()
    broken = np.asarray(ds.broken.values)[np.asarray(ds.simulated.isel(planning=0), bool)]
    rows = [ln for ln in lines if ln.startswith("| ") and ln.split("|")[1].strip().isdigit()]
    assert [int(r.split("|")[1]) for r in rows] == sorted(set(broken.tolist()))
    assert [int(r.split("|")[2]) for r in rows] == [
        int((broken == c).sum()) for c in sorted(set(broken.tolist()))
    ]
    assert len(set(broken.tolist())) >= 6  # the states cover (nearly) every cable
    assert np.asarray(ds.clean).any()  # something recovers cleanly
    # `jaxcable figures --survivability` on the finished store: nothing rolled out again,
    # the plot drawn, the same table as the study printed, written between the doc's markers.
    logs = []
    block = survivability_figures(load_study(CUBE8_SINGLE, CLI_SET), out, tmp_path, logs.append)
    assert not any("rollouts in" in m for m in logs), logs
    assert (tmp_path / "survivability_cube8_single.png").stat().st_size > 10_000
    assert [ln for ln in block.splitlines() if ln in rows] == rows
    assert f"{broken.size} simulated" in block
    doc = "\n".join(["# doc", *SURVIVABILITY_BLOCK, "after"])
    assert block in replace_block(doc, block, SURVIVABILITY_BLOCK)


def test_the_docs_survivability_table_is_generated_and_consistent():
    """docs/recovery.md's table is the block `jaxcable figures --survivability` writes (its
    markers), one row per cable of the cube, the states per cable adding up to the head's."""
    from jaxcable.report.figures import SURVIVABILITY_BLOCK

    text = (Path(__file__).resolve().parent.parent / "docs" / "recovery.md").read_text()
    begin, end = SURVIVABILITY_BLOCK
    block = text.split(begin, 1)[1].split(end, 1)[0]
    rows = [ln.split("|") for ln in block.splitlines() if ln.startswith("| ")]
    rows = [r for r in rows if r[1].strip().isdigit()]
    assert [int(r[1]) for r in rows] == list(range(1, 9))
    total = int(block.split(" simulated failure states")[0].rsplit(" ", 1)[1].replace(",", ""))
    assert sum(int(r[2].replace(",", "")) for r in rows) == total


def test_shipped_robot_files_are_the_test_layouts():
    """`sweeps/robots/cube8.toml` and `hex6.toml` are the 8- and 6-cable layouts the limit and
    recovery tests use (tests/layouts.py), with the paper's mass and motors."""
    from layouts import hexagon_robot

    from jaxcable.io.robot_file import load_robot
    from jaxcable.model.robot import robot_dict

    robots = Path(__file__).resolve().parent.parent / "sweeps" / "robots"
    for name, want in (("cube8", cube_robot(tau_max=40.0)), ("hex6", hexagon_robot())):
        got, ref = robot_dict(load_robot(robots / f"{name}.toml")), robot_dict(want)
        assert got.keys() == ref.keys(), name
        for key in ref:
            np.testing.assert_allclose(got[key], ref[key], rtol=1e-9, atol=1e-9, err_msg=name)


# ---------------------------------------------------------------------------- two broken cables
# Two broken cables (issue 17): both at once, and a second failure during the recovery from the
# first, on the shipped 8-cable cube. The strategy re-plans from the new live set (the limits,
# the connecting-path LP and the tension distribution take a mask of the broken cables); the
# study layer breaks pairs (``broken = "pairs"``, ``second_failure_time``) and reports the
# survivability per pair.
#
# (One module with the single failures: the one-failure rollout of the cube compiles once
# for both.)

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
CUBE8_DOUBLE = SWEEPS / "cube8_double.toml"
PAIR_CLI_SET = ["states.count=28"]
#: Projected Gauss-Seidel sweeps of the reference plant (as test_plant_redundant; it stops at
#: its fixed point).
ITERS_PGS = 200
PAIR = (0, 5)  # cables 1 and 6 (1-based)
DEAD = np.isin(np.arange(8), PAIR)
#: The SPs: the barycentres of the bounded residual slices at z = 1 m (as cube8_double.toml).
SP_FIRST = slice_barycentre(ROBOT, 1.0, PAIR[0], bounded=True)
SP_PAIR = slice_barycentre(ROBOT, 1.0, DEAD, bounded=True)
T_FAIL, T_FAIL2 = 0.3, 0.8


def _pair_case(t_fail2, sp, sp2, broken2=PAIR[1], broken=PAIR[0]):
    f = jnp.float64
    return jc.FailureCase(
        r_fail=jnp.asarray([1.3, 1.0, 1.1], f),
        v_fail=jnp.asarray([0.3, -0.2, 0.1], f),
        t_fail=jnp.asarray(T_FAIL, f),
        sp=jnp.asarray(sp, f),
        broken=jnp.asarray(broken, jnp.int32),
        broken2=jnp.asarray(broken2, jnp.int32),
        t_fail2=jnp.asarray(t_fail2, f),
        sp2=jnp.asarray(sp2, f),
    )


AT_ONCE = _pair_case(T_FAIL, SP_PAIR, SP_PAIR)
#: The shipped case file of a second failure (cable 1 at 0.3 s, cable 6 at 0.8 s) is this case.
CUBE8_SECOND_CASE = SWEEPS / "cube8_second_case.toml"
LATER = _pair_case(T_FAIL2, SP_FIRST, SP_PAIR)


@pytest.fixture(scope="module")
def pair_study(tmp_path_factory):
    """``jaxcable study sweeps/cube8_double.toml`` on 28 states: ``(spec, settings, store,
    stdout lines)``."""
    return _cli_study(CUBE8_DOUBLE, PAIR_CLI_SET, tmp_path_factory.mktemp("cube8d") / "c8d.zarr")


@pytest.fixture(scope="module")
def pair_runs(pair_study):
    """Single rollouts (one compilation: every case has a second failure's fields) of the
    cases above, in the study's settings."""
    spec, settings, _, _ = pair_study
    return {
        name: jax.device_get(jc.simulate(spec.robot, case, settings))
        for name, case in (("at_once", AT_ONCE), ("later", LATER))
    }


def _check_pair_tensions(traj, dead_after):
    """Dead cables carry nothing once broken; live ones stay within [tau_min, tau_max]."""
    t, tau = np.asarray(traj.t), np.asarray(traj.tau)
    for cable, since in dead_after.items():
        assert np.all(tau[t > since + 1e-9, cable] == 0.0), cable
    after = t > T_FAIL + 1e-9
    live = ~np.isin(np.arange(8), list(dead_after))
    lo, hi = np.asarray(ROBOT.tau_min)[0], np.asarray(ROBOT.tau_max)[0]
    assert tau[after][:, live].min() >= lo - TENSION_TOL
    assert tau[after][:, live].max() <= hi + TENSION_TOL


def test_two_cables_broken_at_once_recover_to_the_pairs_safe_pose(pair_runs):
    traj, s = pair_runs["at_once"]
    check_case(ROBOT, AT_ONCE, jc.recovery.Settings(duration=2.0))  # accepted
    assert bool(s.reached_sp) and bool(s.clean), s
    assert int(s.plant_tension_violations) == 0 and int(s.torque_saturated_steps) == 0
    _check_pair_tensions(traj, {PAIR[0]: T_FAIL, PAIR[1]: T_FAIL})
    r_end = np.asarray(traj.r)[-1]
    np.testing.assert_allclose(r_end, SP_PAIR, atol=2e-3)
    # At rest the six live cables hold the weight.
    u = np.asarray(ROBOT.anchors) - r_end
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    weight = float(ROBOT.mass) * np.asarray(ROBOT.gravity)
    np.testing.assert_allclose(np.asarray(traj.tau)[-1] @ u + weight, 0.0, atol=0.05)
    assert float(s.hold_position_error_m) < 2e-3


def test_a_second_failure_during_the_recovery_restarts_the_strategy(pair_runs, pair_study):
    _, settings, _, _ = pair_study
    traj, s = pair_runs["later"]
    t, ph, tau = np.asarray(traj.t), np.asarray(traj.phase), np.asarray(traj.tau)
    detect2 = T_FAIL2 + settings.detection_delay
    # Before the second failure the first recovery reached the first cable's SP and held it;
    # cable 6 pulled until it broke.
    before = (t > T_FAIL + 0.4) & (t < T_FAIL2 - 1e-9)
    assert np.all(ph[(t > T_FAIL2 - 0.05) & (t < T_FAIL2 - 1e-9)] == Phase.HOLD)
    assert tau[before, PAIR[1]].min() > 1.0
    np.testing.assert_allclose(np.asarray(traj.r)[np.flatnonzero(before)[-1]], SP_FIRST, atol=5e-3)
    # Then the strategy starts again from the new live set: off the hold, a new line, a new
    # hold at the pair's SP.
    after = t > detect2 + 1e-9
    assert ph[after][0] in (Phase.CONNECTING, Phase.LINE)
    assert np.any(ph[after] == Phase.LINE) and ph[-1] == Phase.HOLD
    _check_pair_tensions(traj, {PAIR[0]: T_FAIL, PAIR[1]: T_FAIL2})
    np.testing.assert_allclose(np.asarray(traj.r)[-1], SP_PAIR, atol=2e-3)
    assert bool(s.reached_sp) and bool(s.clean), s
    # Judged from the second run: its hold starts after the second failure, the recovery time
    # counts from the first failure to the end at the pair's SP.
    assert float(s.strategy_time_s) > T_FAIL2 - T_FAIL
    assert T_FAIL2 - T_FAIL < float(s.recovery_time_s) <= float(s.strategy_time_s) + 0.05
    assert 0.0 <= float(s.connecting_path_s) < 0.2
    # The final position error and speed are those at the start of the second hold (the end
    # of the restarted strategy), not of the first.
    k = np.flatnonzero(after & (ph == Phase.HOLD))[0]
    r, v = np.asarray(traj.r)[k], np.asarray(traj.v)[k]
    np.testing.assert_allclose(
        float(s.final_position_error_m), np.linalg.norm(r - SP_PAIR), atol=1e-12
    )
    np.testing.assert_allclose(float(s.final_speed_m_s), np.linalg.norm(v), atol=1e-12)


def test_the_plant_through_a_two_failure_rollout_equals_the_reference_integrator(
    pair_runs, pair_study
):
    """The plant of the whole rollout with a second failure, replayed in NumPy
    (:func:`jaxcable.reference.integrate_plant`: the reference LCP by projected Gauss-Seidel,
    no enumeration, no warm start; semi-implicit Euler) from the state at the first simulated
    step, with the rollout's stored torques and live sets: the stored positions, velocities
    and tensions of every control step, through both failures (measured: 7e-16 m, 4e-15 m/s,
    7e-12 N over the 1,700 steps)."""
    from jaxcable.recovery.plant import rest_state
    from jaxcable.recovery.rollout import nominal_state
    from jaxcable.reference import integrate_plant

    spec, settings, _, _ = pair_study
    robot, case = spec.robot, LATER
    traj, _ = pair_runs["later"]
    dt = 1.0 / settings.rate
    t = np.arange(len(traj.t)) * dt  # each step's start, as the rollout's k * dt
    cable = np.arange(8)
    dead = ((cable == PAIR[0]) & (t[:, None] >= T_FAIL)) | (
        (cable == PAIR[1]) & (t[:, None] >= T_FAIL2)
    )
    j = np.flatnonzero(t >= T_FAIL)[0]  # the first simulated step (before: the nominal motion)
    _, l0 = rest_state(robot, case.r_fail - case.v_fail * case.t_fail, case.v_fail)
    st = nominal_state(robot, case, l0, traj.t[j - 1])
    np.testing.assert_array_equal(np.asarray(st.r), traj.r[j - 1])  # the prescribed state
    r, v, tau = integrate_plant(
        robot,
        st.r,
        st.v,
        st.theta,
        st.omega,
        np.asarray(l0),
        traj.c[j:],
        (~dead[j:]).astype(float),
        dt,
        settings.substeps,
        float(settings.stab_omega),
        iterations=ITERS_PGS,
    )
    assert np.all(tau[:, PAIR[0]] == 0) and np.all(tau[t[j:] >= T_FAIL2, PAIR[1]] == 0)
    assert tau[t[j:] < T_FAIL2 - 1e-9, PAIR[1]].min() > 1.0  # cable 6 pulled until it broke
    assert np.abs(r - traj.r[j:]).max() < 1e-12
    assert np.abs(v - traj.v[j:]).max() < 1e-11
    assert np.abs(tau - traj.tau[j:]).max() < 1e-9


def test_the_second_failure_case_file(pair_runs, tmp_path):
    """`sweeps/cube8_second_case.toml` (`[second_failure]`: cable, time and the pair's SP) is
    the case above, its rollout's time series names the second failure, and a pair of two
    cables at once needs no first SP; bad second failures are one-line errors."""
    from jaxcable.errors import ConfigError
    from jaxcable.io.case_file import case_from_dict, load_case
    from jaxcable.io.toml import read_toml
    from jaxcable.recovery.dataset import trajectory_dataset

    loaded = load_case(CUBE8_SECOND_CASE)
    assert (loaded.broken_cable, loaded.second_cable) == (1, 6)
    for name in ("r_fail", "v_fail", "t_fail", "sp", "broken", "broken2", "t_fail2", "sp2"):
        want = getattr(LATER, name)
        np.testing.assert_allclose(getattr(loaded.case, name), want, atol=1e-12, err_msg=name)
    traj, s = pair_runs["later"]
    ds = trajectory_dataset(loaded.robot, traj, s, loaded.info, loaded.case)
    assert int(ds.broken) == 1 and int(ds.broken2) == 6 and float(ds.t_fail2) == T_FAIL2
    np.testing.assert_allclose(ds.sp2.values, SP_PAIR, atol=1e-12)
    assert ds.attrs["case_second_cable"] == 6
    # Both at once: [second_failure] at the first failure's time, no [safe_pose].
    data, _ = read_toml(CUBE8_SECOND_CASE)
    del data["safe_pose"]
    data["second_failure"]["time"] = data["failure"]["time"]
    once = case_from_dict(data, "once.toml", base_dir=CUBE8_SECOND_CASE.parent).case
    np.testing.assert_allclose(once.sp, SP_PAIR, atol=1e-12)
    np.testing.assert_allclose(once.sp2, SP_PAIR, atol=1e-12)
    for over, match in (
        ("second_failure.time=0.1", r"second_failure\.time.*comes before the first"),
        ("second_failure.cable=1", r"second_failure\.cable.*must differ from the first"),
        ("second_failure.cable=9", r"second_failure\.cable.*1\.\.8"),
        ("second_failure.safe_pose.height=5.0", r"second_failure\.safe_pose\.height"),
        ('robot.file="robots/paper.toml"', "4 cables with two broken leave 2 live"),
    ):
        with pytest.raises(ConfigError, match=match) as err:
            load_case(CUBE8_SECOND_CASE, [over, "robot.broken=1"])
        assert "\n" not in str(err.value), over


def test_pair_study_through_the_cli(pair_study, pair_runs, tmp_path):
    """`jaxcable study sweeps/cube8_double.toml`: pairs in the store (``broken2``, the pair's
    SP), the survivability printed per pair, the batch equal to single rollouts."""
    from jaxcable.io import open_study
    from jaxcable.report.comparison import survivability
    from jaxcable.report.plots import plot_survivability

    spec, settings, out, lines = pair_study
    ds = open_study(out).load()
    sim = np.asarray(ds.simulated.isel(planning=0), bool)
    b1, b2 = np.asarray(ds.broken.values), np.asarray(ds.broken2.values)
    assert np.all(b2 > b1) and len(set(zip(b1[sim], b2[sim], strict=True))) >= 20
    np.testing.assert_array_equal(ds.t_fail2.values, ds.t_fail.values)  # both at once
    for i in np.flatnonzero(sim)[:4]:
        dead = np.isin(np.arange(8), [b1[i] - 1, b2[i] - 1])
        np.testing.assert_allclose(
            ds.sp.values[i], slice_barycentre(ROBOT, 1.0, dead, bounded=True), atol=1e-12
        )
        assert bool(static_equilibrium(ROBOT, ds.sp.values[i], dead))
    rows = [ln.split("|")[1].strip() for ln in lines if ln.startswith("| ") and "-" in ln[:8]]
    summary = survivability(ds)["variants"]["actuator"]
    assert rows == list(summary) and all("-" in r for r in rows)
    assert sum(v["states"] for v in summary.values()) == int(sim.sum())
    cases = spec.states.cases()
    for i in np.flatnonzero(sim)[:3]:
        case = jax.tree_util.tree_map(lambda x, i=i: x[i], cases)
        one = jax.device_get(jc.simulate(spec.robot, case, settings)[1])
        for name in ("clean", "reached_sp", "recovery_time_s", "max_live_tension_N", "replans"):
            np.testing.assert_allclose(
                ds[name].values[0, i], getattr(one, name), rtol=1e-9, equal_nan=True, err_msg=name
            )
    path = tmp_path / "pairs.png"
    plot_survivability(ds).savefig(path, dpi=80)
    assert path.stat().st_size > 10_000
    # The clean-share maps: one panel per pair in the store (not pooled by the first cable),
    # eight to a row, the pair's final SP starred and both broken anchors crossed.
    from jaxcable.report.plots import plot_study_maps

    fig = plot_study_maps(ds)
    shown = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    pairs = sorted(set(zip(b1[sim].tolist(), b2[sim].tolist(), strict=True)))
    assert [ax.get_title() for ax in shown] == [
        f"actuator, cables {a}-{b} broken" for a, b in pairs
    ]
    assert len(fig.axes) - 1 == 8 * -(-len(pairs) // 8)  # the grid (and the colour bar)
    first = shown[0]
    star = first.collections[1].get_offsets()[0]  # after the mesh: the star, anchors, crosses
    i = np.flatnonzero(sim & (b1 == pairs[0][0]) & (b2 == pairs[0][1]))[0]
    np.testing.assert_allclose(star, ds.sp2.values[i, :2])
    crossed = first.collections[-1].get_offsets()
    np.testing.assert_allclose(
        crossed, np.asarray(ROBOT.anchors)[[pairs[0][0] - 1, pairs[0][1] - 1], :2]
    )
    fig.savefig(tmp_path / "maps.png", dpi=40)


def _study_text(broken, extra=""):
    return f"""
name = "t"
[robot]
file = "{SWEEPS / "robots" / "cube8.toml"}"
[states]
count = 64
seed = 3
broken = {broken}
time = 0.3
x = {{ min = 0.6, max = 1.4 }}
y = {{ min = 0.6, max = 1.4 }}
z = {{ min = 0.6, max = 1.4 }}
speed = {{ min = 0.0, max = 0.5 }}
{extra}
[safe_pose]
height = 1.0
bounded = true
[planning]
variants = ["actuator"]
[simulation]
duration = 2.5
"""


def _load(tmp_path, text):
    from jaxcable.io.study_file import load_study

    path = tmp_path / "s.toml"
    path.write_text(text)
    return load_study(path).spec


def test_second_failure_times_and_safe_poses_of_sampled_pairs(tmp_path):
    spec = _load(
        tmp_path, _study_text("[2, [1, 6]]", "second_failure_time = { min = 0.2, max = 1.0 }")
    )
    st = spec.states.table()
    pair = st.broken2 >= 0
    assert 0 < pair.sum() < st.n  # a single and a pair, mixed
    delay = st.t_fail2 - st.t_fail
    assert np.all((delay[pair] >= 0.2) & (delay[pair] <= 1.0)) and np.ptp(delay[pair]) > 0.5
    np.testing.assert_array_equal(delay[~pair], 0.0)
    np.testing.assert_allclose(st.sp[pair], np.broadcast_to(SP_FIRST, st.sp[pair].shape))
    np.testing.assert_allclose(st.sp2[pair], np.broadcast_to(SP_PAIR, st.sp2[pair].shape))
    np.testing.assert_array_equal(st.sp2[~pair], st.sp[~pair])
    assert set(spec.sp) == {1, (0, 5), 0}  # the first cable's SP is needed too
    from jaxcable.io.design_file import SensitivityFile

    with pytest.raises(InputError, match="sensitivity study takes one broken cable"):
        SensitivityFile(spec, None)  # its limit metrics are per broken cable
    # The same states from rows alone (index-addressable, as a chunk makes its own).
    rows = spec.states.rows(10, 20)
    for name in ("broken", "broken2", "t_fail2", "sp", "sp2"):
        np.testing.assert_array_equal(getattr(rows, name), getattr(st, name)[10:20])


def test_every_pair_and_a_grid_of_second_failure_times():
    """``broken = "pairs"`` is every pair ``a < b``; a grid takes the second failure's times
    as its last axis (the first cable's SP until then, the pair's after)."""
    from jaxcable.io.study_file import _broken_sets
    from jaxcable.io.toml import Source
    from jaxcable.studies.states import Interval, Levels, StateSampling

    pairs = _broken_sets("pairs", Source("t.toml"), 8)
    assert len(pairs) == 28 and pairs[0] == [1, 2] and pairs[-1] == [7, 8]
    smp = StateSampling(
        x=Levels((0.8, 1.2)),
        y=Levels((1.0,)),
        z=Levels((1.0,)),
        speed=Levels((0.0,)),
        direction=np.array([[1.0, 0.0, 0.0]]),
        time=Levels((0.3,)),
        broken=((0, 5), 2),
        sampling="grid",
        region="box",
        second_delay=Interval(0.0, 0.5, num=3),
    )
    sp_of = {(0, 5): SP_PAIR, 0: SP_FIRST, 2: np.array([1.0, 1.0, 1.0])}
    st = smp.generate(ROBOT, sp_of)
    assert st.n == 2 * 2 * 3  # sets x x-levels x delays
    delay = st.t_fail2 - st.t_fail
    pair = st.broken2 == 5
    np.testing.assert_allclose(np.unique(delay[pair]), [0.0, 0.25, 0.5])
    np.testing.assert_array_equal(delay[~pair], 0.0)
    np.testing.assert_allclose(st.sp[pair & (delay == 0)], np.broadcast_to(SP_PAIR, (2, 3)))
    np.testing.assert_allclose(st.sp[pair & (delay > 0)], np.broadcast_to(SP_FIRST, (4, 3)))
    np.testing.assert_allclose(st.sp2[pair], np.broadcast_to(SP_PAIR, (6, 3)))


@pytest.mark.parametrize(
    ("broken", "extra", "match"),
    [
        ("[1, 2]", "second_failure_time = 0.5", "second failure needs pairs"),
        ("[[1, 1]]", "", "pairs of two different cables"),
        ("[[1, 2], [1, 2]]", "", "distinct broken sets"),
        ("[[1, 9]]", "", r"cable numbers 1\.\.8"),
    ],
)
def test_bad_pair_studies_are_one_line_errors(tmp_path, broken, extra, match):
    from jaxcable.errors import ConfigError

    with pytest.raises(ConfigError, match=match) as err:
        _load(tmp_path, _study_text(broken, extra))
    assert "\n" not in str(err.value)


def test_two_failures_on_a_four_cable_robot_are_refused():
    paper = jc.paper_robot()
    case = jc.FailureCase(
        r_fail=jnp.array([0.2, 0.0, 0.4]),
        v_fail=jnp.zeros(3),
        t_fail=jnp.asarray(0.3),
        sp=jnp.array([0.0, 0.0, 0.3]),
        broken=jnp.asarray(2),
        broken2=jnp.asarray(0),
    )
    with pytest.raises(InputError, match="4 cables with two broken leave 2 live"):
        check_case(paper, case, jc.recovery.Settings(duration=2.0))


def test_bad_second_failures_are_refused():
    settings = jc.recovery.Settings(duration=2.0)
    with pytest.raises(InputError, match="must differ from the first"):
        check_case(ROBOT, _pair_case(T_FAIL, SP_PAIR, SP_PAIR, broken2=PAIR[0]), settings)
    with pytest.raises(InputError, match="sp2: .* not in the residual static workspace"):
        # the first cable's SP (off the pair's residual slice) as the final SP
        far = np.array([1.0, 0.55, 1.0])
        assert not bool(static_equilibrium(ROBOT, far, DEAD))
        check_case(ROBOT, _pair_case(T_FAIL2, SP_FIRST, far), settings)
    with pytest.raises(InputError, match="t_fail2: the second failure cannot come before"):
        _pair_case(0.1, SP_PAIR, SP_PAIR)
    with pytest.raises(InputError, match="give broken2"):
        jc.FailureCase(
            r_fail=jnp.ones(3),
            v_fail=jnp.zeros(3),
            t_fail=0.3,
            sp=jnp.ones(3),
            broken=0,
            t_fail2=0.5,
        )


def test_the_docs_pair_table_is_generated_and_consistent():
    """docs/recovery.md's double-failure table is the block `jaxcable figures
    --survivability-double` writes: one row per pair of the cube's cables, the states per pair
    adding up to the head's, and the shares the counts give."""
    from itertools import combinations

    from jaxcable.report.figures import SURVIVABILITY_DOUBLE_BLOCK
    from jaxcable.stats import wilson_interval

    text = (Path(__file__).resolve().parent.parent / "docs" / "recovery.md").read_text()
    begin, end = SURVIVABILITY_DOUBLE_BLOCK
    block = text.split(begin, 1)[1].split(end, 1)[0]
    rows = [ln.split("|") for ln in block.splitlines() if ln.startswith("| ") and "-" in ln[:8]]
    assert [r[1].strip() for r in rows] == [f"{a}-{b}" for a, b in combinations(range(1, 9), 2)]
    total = int(block.split(" simulated failure states")[0].rsplit(" ", 1)[1].replace(",", ""))
    assert sum(int(r[2].replace(",", "")) for r in rows) == total
    for r in rows:  # each share's interval is the Wilson interval of its share and count
        n = int(r[2].replace(",", ""))
        share, lo = float(r[3].split("%")[0]), float(r[3].split("[")[1].split(",")[0])
        k = round(share / 100 * n)
        assert abs(100 * wilson_interval(k, n)[0] - lo) < 0.06, r
