"""The recovery on robots with more than 4 cables (issue 17): an 8-cable cube frame with one
cable broken recovers through the same batch-native rollout (the exact tension distribution and
connecting-path LP of :mod:`jaxcable.recovery.redundant` in place of the 3-live ones)."""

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
    # The dtypes of a study's states (``FailureStates.cases``): one compilation for both.
    return jc.FailureCase(
        r_fail=jnp.asarray(r, jnp.float64),
        v_fail=jnp.asarray(v, jnp.float64),
        t_fail=jnp.asarray(0.5, jnp.float64),
        sp=jnp.array([1.0, 1.0, 1.0], jnp.float64),
        broken=jnp.asarray(broken, jnp.int32),
    )


CASES = [
    _case([1.3, 1.0, 1.1], [0.3, -0.2, 0.1], 0),
    _case([0.7, 1.2, 0.9], [-0.2, 0.3, -0.1], 5),
]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """``jaxcable study sweeps/cube8_single.toml`` on 24 states: ``(spec, store, stdout lines)``
    and the study's settings for its one variant (as data, as the study rolls it out)."""
    from jaxcable.cli import main
    from jaxcable.io.study_file import load_study
    from jaxcable.recovery.types import planning_settings

    out = tmp_path_factory.mktemp("cube8") / "c8.zarr"
    buf = io.StringIO()
    args = ["study", str(CUBE8_SINGLE), "--out", str(out), "--no-progress"]
    with contextlib.redirect_stdout(buf):
        assert main(args + [a for kv in CLI_SET for a in ("--set", kv)]) == 0
    spec = load_study(CUBE8_SINGLE, CLI_SET).spec
    settings = planning_settings(spec.settings, "actuator", among=spec.planning)
    return spec, settings, out, buf.getvalue().splitlines()


@pytest.fixture(scope="module")
def single(study):
    # The study's robot and settings (the shipped cube8.toml: ROBOT's values, a test below):
    # one compilation of the single rollout for these cases and the study's states.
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
    """The study's batch (24 states, sharded over the devices) against single rollouts of
    eight of its states, every metric: flags and counts exactly, values to 1e-9."""
    from jaxcable.io import open_study

    spec, settings, out, _ = study
    ds = open_study(out).load().isel(planning=0)
    cases = spec.states.cases()
    sim = np.flatnonzero(np.asarray(ds.simulated.values, bool))
    assert sim.size >= 16
    for i in sim[:8]:
        case = jax.tree_util.tree_map(lambda x, i=i: x[i], cases)
        one = jax.device_get(jc.simulate(spec.robot, case, settings)[1])
        for name, value in one._asdict().items():
            got = ds[name].values[i]
            if np.asarray(value).dtype.kind == "f":
                np.testing.assert_allclose(
                    got, value, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f"{i} {name}"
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
