"""Two broken cables (issue 17): both at once, and a second failure during the recovery from the
first, on the shipped 8-cable cube. The strategy re-plans from the new live set (the limits,
the connecting-path LP and the tension distribution take a mask of the broken cables); the
study layer breaks pairs (``broken = "pairs"``, ``second_failure_time``) and reports the
survivability per pair."""

import contextlib
import io
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcable as jc
from jaxcable.errors import InputError
from jaxcable.io.robot_file import load_robot
from jaxcable.limits.workspace import slice_barycentre, static_equilibrium
from jaxcable.recovery.types import Phase
from jaxcable.recovery.validate import check_case

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
ROBOT = load_robot(SWEEPS / "robots" / "cube8.toml")
CUBE8_DOUBLE = SWEEPS / "cube8_double.toml"
CLI_SET = ["states.count=28"]
PAIR = (0, 5)  # cables 1 and 6 (1-based)
DEAD = np.isin(np.arange(8), PAIR)
#: The SPs: the barycentres of the bounded residual slices at z = 1 m (as cube8_double.toml).
SP_FIRST = slice_barycentre(ROBOT, 1.0, PAIR[0], bounded=True)
SP_PAIR = slice_barycentre(ROBOT, 1.0, DEAD, bounded=True)
T_FAIL, T_FAIL2 = 0.3, 0.8
TENSION_TOL = 0.05  # N: the plant's tensions (as test_recovery_redundant)


def _case(t_fail2, sp, sp2, broken2=PAIR[1], broken=PAIR[0]):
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


AT_ONCE = _case(T_FAIL, SP_PAIR, SP_PAIR)
LATER = _case(T_FAIL2, SP_FIRST, SP_PAIR)
#: A sample of a two-failure batch with no second failure (broken2 = -1).
NO_SECOND = _case(T_FAIL, SP_FIRST, SP_FIRST, broken2=-1)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """``jaxcable study sweeps/cube8_double.toml`` on 28 states: ``(spec, settings, store,
    stdout lines)``."""
    from jaxcable.cli import main
    from jaxcable.io.study_file import load_study
    from jaxcable.recovery.types import planning_settings

    out = tmp_path_factory.mktemp("cube8d") / "c8d.zarr"
    buf = io.StringIO()
    args = ["study", str(CUBE8_DOUBLE), "--out", str(out), "--no-progress"]
    with contextlib.redirect_stdout(buf):
        assert main(args + [a for kv in CLI_SET for a in ("--set", kv)]) == 0
    spec = load_study(CUBE8_DOUBLE, CLI_SET).spec
    settings = planning_settings(spec.settings, "actuator", among=spec.planning)
    return spec, settings, out, buf.getvalue().splitlines()


@pytest.fixture(scope="module")
def runs(study):
    """Single rollouts (one compilation: every case has a second failure's fields) of the
    cases above, in the study's settings."""
    spec, settings, _, _ = study
    return {
        name: jax.device_get(jc.simulate(spec.robot, case, settings))
        for name, case in (("at_once", AT_ONCE), ("later", LATER), ("no_second", NO_SECOND))
    }


def _check_tensions(traj, dead_after):
    """Dead cables carry nothing once broken; live ones stay within [tau_min, tau_max]."""
    t, tau = np.asarray(traj.t), np.asarray(traj.tau)
    for cable, since in dead_after.items():
        assert np.all(tau[t > since + 1e-9, cable] == 0.0), cable
    after = t > T_FAIL + 1e-9
    live = ~np.isin(np.arange(8), list(dead_after))
    lo, hi = np.asarray(ROBOT.tau_min)[0], np.asarray(ROBOT.tau_max)[0]
    assert tau[after][:, live].min() >= lo - TENSION_TOL
    assert tau[after][:, live].max() <= hi + TENSION_TOL


def test_two_cables_broken_at_once_recover_to_the_pairs_safe_pose(runs):
    traj, s = runs["at_once"]
    check_case(ROBOT, AT_ONCE, jc.recovery.Settings(duration=2.0))  # accepted
    assert bool(s.reached_sp) and bool(s.clean), s
    assert int(s.plant_tension_violations) == 0 and int(s.torque_saturated_steps) == 0
    _check_tensions(traj, {PAIR[0]: T_FAIL, PAIR[1]: T_FAIL})
    r_end = np.asarray(traj.r)[-1]
    np.testing.assert_allclose(r_end, SP_PAIR, atol=2e-3)
    # At rest the six live cables hold the weight.
    u = np.asarray(ROBOT.anchors) - r_end
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    weight = float(ROBOT.mass) * np.asarray(ROBOT.gravity)
    np.testing.assert_allclose(np.asarray(traj.tau)[-1] @ u + weight, 0.0, atol=0.05)
    assert float(s.hold_position_error_m) < 2e-3


def test_a_second_failure_during_the_recovery_restarts_the_strategy(runs, study):
    _, settings, _, _ = study
    traj, s = runs["later"]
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
    _check_tensions(traj, {PAIR[0]: T_FAIL, PAIR[1]: T_FAIL2})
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


def test_no_second_failure_in_a_two_failure_batch_is_the_one_failure_rollout(runs, study):
    """A sample with ``broken2 = -1`` (as a study mixing single and pair failures makes)
    equals the one-failure program of the same state: the masked limits are exact."""
    spec, settings, _, _ = study
    one = jc.FailureCase(
        r_fail=NO_SECOND.r_fail,
        v_fail=NO_SECOND.v_fail,
        t_fail=NO_SECOND.t_fail,
        sp=NO_SECOND.sp,
        broken=NO_SECOND.broken,
    )
    _, ref = jax.device_get(jc.simulate(spec.robot, one, settings))
    _, got = runs["no_second"]
    for name, value in ref._asdict().items():
        if np.asarray(value).dtype.kind == "f":
            np.testing.assert_allclose(
                getattr(got, name), value, rtol=1e-7, atol=1e-9, equal_nan=True, err_msg=name
            )
        else:
            assert getattr(got, name) == value, (name, getattr(got, name), value)


def test_pair_study_through_the_cli(study, runs, tmp_path):
    """`jaxcable study sweeps/cube8_double.toml`: pairs in the store (``broken2``, the pair's
    SP), the survivability printed per pair, the batch equal to single rollouts."""
    from jaxcable.io import open_study
    from jaxcable.report.comparison import survivability
    from jaxcable.report.plots import plot_survivability

    spec, settings, out, lines = study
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
    from jaxcable.errors import PlotError
    from jaxcable.report.plots import plot_study_maps

    with pytest.raises(PlotError, match="draw --var survivability"):
        plot_study_maps(ds)  # per broken cable: pairs would be pooled by their first cable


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
        check_case(ROBOT, _case(T_FAIL, SP_PAIR, SP_PAIR, broken2=PAIR[0]), settings)
    with pytest.raises(InputError, match="sp2: .* not in the residual static workspace"):
        # the first cable's SP (off the pair's residual slice) as the final SP
        far = np.array([1.0, 0.55, 1.0])
        assert not bool(static_equilibrium(ROBOT, far, DEAD))
        check_case(ROBOT, _case(T_FAIL2, SP_FIRST, far), settings)
    with pytest.raises(InputError, match="t_fail2: the second failure cannot come before"):
        _case(0.1, SP_PAIR, SP_PAIR)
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
