"""Design with gradients: every objective's gradient against central finite differences
(float64), NaN gradients at infeasible points of the limits, the SP margin against the
residual workspace, the tuning and sensitivity commands (files, resume, refusal); then the
tuner's screen, its optimiser status and its held-out verdict (the second half).

One module for one problem: the small tuning below (6 training and 6 held-out states, 1 s)
compiles its gradient (~65-85 s) and rollout once for both halves (two modules on two xdist
workers at once compiled the gradient twice)."""

import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcable import paper_robot
from jaxcable.cli import main
from jaxcable.design import (
    Variable,
    braking_margin,
    cvar,
    size_cost,
    sp_tension_margin,
    value_and_grad,
)
from jaxcable.design.optimize import minimize_bounded
from jaxcable.design.screen import candidates, rank_key, ranking, run_screen
from jaxcable.design.tune import (
    TuneSpec,
    evaluate_states,
    shared_states,
    verdict_metrics,
    verdicts,
)
from jaxcable.errors import ConfigError, InputError
from jaxcable.io.design_file import load_sensitivity, load_tune
from jaxcable.limits import accel_limits, static_equilibrium
from jaxcable.stats import paired_difference
from jaxcable.studies.states import quasi_random

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "sweeps" / "tune_safe_pose.toml"
SENS = ROOT / "sweeps" / "sensitivity.toml"
#: A small, short version of the shipped tuning (the same compiled rollout everywhere here).
SMALL = [
    "states.count=6",
    "held_out.count=6",
    "simulation.duration=1.0",
    "screen.count=0",
    'objective.kind="cost"',  # the smooth cost: 6 clean states give the surrogate no slope
]


def _fd(f, x, h):
    x = np.asarray(x, float)
    out = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h[j] if np.ndim(h) else h
        out.append((float(f(x + e)) - float(f(x - e))) / (2 * e[j]))
    return np.array(out)


@pytest.fixture(scope="module")
def tune_spec():
    # The tuning of the CLI test below (the same compiled gradient: the cache serves it).
    return load_tune(TUNE, [*SMALL, "optimizer.maxiter=2"])


def _kept():
    """The session's program store installed, as the command line installs it: the tests of
    this module share one compiled derivative (and load it, not compile it again)."""
    from jaxcable import xla
    from jaxcable.runs.programs import store_for_cache

    return xla.keeping_programs(store_for_cache())


def test_recovery_objective_gradient_matches_finite_differences(tune_spec):
    spec = tune_spec
    vg = value_and_grad(spec)

    def f(x):  # the objective's value, from the same compiled program
        return vg(jnp.asarray(x))[0]

    # Through the session's program store, as the command line runs it: the tuning command
    # below then loads this compiled derivative instead of compiling it again (~65 s).
    with _kept():
        for x in (spec.space.initial, np.array([0.8, 0.7, 0.35])):
            g = vg(jnp.asarray(x))[1]
            fd = _fd(f, x, 1e-6)
            # A cut gradient path (stop_gradient, a constant) gives 0 here, not the FD.
            assert np.all(np.abs(fd) > 1e-3), fd
            np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4)
    # The actuator floats' derivatives: tests/test_design.py::test_sensitivity_cli (the
    # recovery cost's elasticities w.r.t. rho and c_max against central differences).


def test_braking_margin_gradient_and_nan_where_infeasible():
    rng = np.random.default_rng(3)
    r = jnp.asarray(rng.uniform([0.4, 0.3, 0.25], [2.0, 1.3, 0.5], (6, 3)))
    v = jnp.asarray(rng.normal(size=(6, 3)) * 0.3)
    sp = jnp.broadcast_to(jnp.array([0.55, 0.6, 0.3]), (6, 3))
    broken = jnp.full(6, 2)

    @jax.jit  # (eagerly, each of its operations would compile on its own)
    def f(p):  # the SP and the drum radius
        return braking_margin(paper_robot(rho=p[3]), r, v, sp.at[:, :].set(p[:3]), broken)

    for p in (np.array([0.55, 0.6, 0.3, 0.04]), np.array([0.7, 0.5, 0.35, 0.05])):
        g = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(p)))
        fd = _fd(f, p, 1e-6)
        assert np.all(np.isfinite(g)) and np.abs(fd).max() > 1e-2
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)
    # An infeasible point on a line: the value and the gradient are NaN, not a silent 0.
    far = jnp.array([[2.2, -1.0, 0.3]])
    fast = jnp.array([[2.0, 0.0, 0.0]])
    g = jax.jit(
        jax.jacfwd(lambda p: braking_margin(paper_robot(rho=p), far, fast, sp[:1], broken[:1]))
    )(0.04)
    assert np.isnan(float(g))


def test_limits_gradient_is_nan_at_infeasible_points_and_finite_elsewhere():
    sp = jnp.array([0.55, 0.6, 0.3])
    v = jnp.array([2.0, 0.0, 0.0])

    def a_min(rho, r):
        return accel_limits(paper_robot(rho=rho), r, sp - r, v, broken=2).a_min

    bad, good = jnp.array([2.2, -1.0, 0.3]), jnp.array([1.85, 0.55, 0.4])
    assert not bool(accel_limits(paper_robot(), bad, sp - bad, v, broken=2).feasible)
    assert np.isnan(float(jax.jacfwd(a_min)(0.04, bad)))
    assert np.isfinite(float(jax.jacfwd(a_min)(0.04, good)))
    # Masking the infeasible samples out gives a finite gradient (forward mode).
    r = jnp.stack([bad, good])
    d = jnp.broadcast_to(sp, r.shape) - r

    def masked(rho):
        lim = accel_limits(paper_robot(rho=rho), r, d, v, broken=2)
        return jnp.sum(jnp.where(lim.feasible, lim.a_min, 0.0))

    assert np.isfinite(float(jax.jacfwd(masked)(0.04)))


def test_sp_margin_is_the_residual_workspace_and_its_gradient_is_exact():
    robot = paper_robot()
    rng = np.random.default_rng(5)
    pts = rng.uniform([0.05, 0.05, 0.05], [2.35, 1.55, 0.95], (200, 3))
    for b in (0, 2):
        margin = np.array([float(sp_tension_margin(robot, jnp.asarray(p), b)) for p in pts])
        inside = np.array([bool(static_equilibrium(robot, p, b)) for p in pts])
        assert inside.any() and (~inside).any()
        clear = np.abs(margin) > 1e-6
        np.testing.assert_array_equal((margin >= 0)[clear], inside[clear])
    p = np.array([0.55, 0.6, 0.3])
    g = np.asarray(jax.grad(lambda q: sp_tension_margin(robot, q, 2))(jnp.asarray(p)))
    fd = _fd(lambda q: sp_tension_margin(robot, jnp.asarray(q), 2), p, 1e-6)
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    assert np.abs(fd).max() > 1.0


def test_size_cost_and_cvar():
    g = jax.grad(lambda c: size_cost(paper_robot(c_max=c), torque=2.0))(2.0)
    np.testing.assert_allclose(float(g), 2.0)
    x = jnp.arange(10.0)
    np.testing.assert_allclose(float(cvar(x, 0.8)), 8.5)
    np.testing.assert_allclose(np.asarray(jax.grad(lambda y: cvar(y, 0.8))(x))[-2:], [0.5, 0.5])


def test_design_files_reject_bad_input_with_the_key_named(tmp_path):
    text = TUNE.read_text()
    with pytest.raises(ConfigError, match=r"\[design\] sp.3.q"):
        load_tune(TUNE, ["design.sp.3.q={min=0,max=1}"])
    with pytest.raises(ConfigError, match=r"sp.3.x.*outside"):
        load_tune(TUNE, ["design.sp.3.x={min=0.6,max=1.0}"])
    with pytest.raises(ConfigError, match=r"cable 2 is not a broken cable"):
        load_tune(TUNE, ["design.sp.2.x={min=0.3,max=1.0}"])
    with pytest.raises(ConfigError, match=r"objective.tracking=-1: expected a non-negative"):
        load_tune(TUNE, ["objective.tracking=-1"])
    with pytest.raises(ConfigError, match=r"sensitivity.params=.*expected \"all\""):
        load_sensitivity(SENS, ['sensitivity.params=["robot.colour"]'])
    bad = tmp_path / "t.toml"
    robot = ROOT / "sweeps" / "robots" / "paper.toml"
    text = text.replace('file = "robots/paper.toml"', f'file = "{robot}"')
    bad.write_text(text.replace("[held_out]", "[held_out]\nwhen = 1"))
    with pytest.raises(ConfigError, match=r"\[held_out\] unknown key"):
        load_tune(bad)
    with pytest.raises(InputError):
        Variable("robot.rho", 0.1, 0.05, 0.07)


def test_tune_cli_writes_history_and_result_and_resumes(tmp_path, capsys):
    out = tmp_path / "tune"
    args = ["tune", str(TUNE), "--out", str(out), "--no-progress"]
    args += [f"--set={s}" for s in [*SMALL, "optimizer.maxiter=2"]]
    assert main(args) == 0
    result = json.loads((out / "result.json").read_text())
    for key in (
        "params_initial",
        "params_final",
        "objective_initial",
        "objective_final",
        "iterations",
        "held_out",
    ):
        assert key in result
    assert result["params_initial"]["sp"]["3"] == [0.55, 0.6, 0.3]
    assert result["objective_final"] < result["objective_initial"]
    for design in ("initial", "final"):
        h = result["held_out"][design]
        assert h["states"] > 0 and 0 <= h["clean_share"] <= 1
    # No [screen]: one start from the initial design, its best iterate by the objective; the
    # optimiser's status recorded; the two designs paired on the same held-out states.
    assert result["screen"] is None and len(result["starts"]) == 1
    assert result["chosen"] == {
        "start": 0,
        "candidate": None,
        "design": "refined",
        "by": "objective",
    }
    opt = result["optimizer"]
    assert set(opt) == {"success", "status", "message", "iterations", "evaluations"}
    assert opt["status"] in (0, 1) and 1 <= opt["iterations"] <= 2 and opt["message"]
    assert result["starts"][0]["optimizer"] == opt
    paired = result["held_out"]["paired"]
    flips = paired["not_to_clean"]["count"] - paired["clean_to_not"]["count"]
    assert paired["difference"] == pytest.approx(flips / paired["states"], abs=1e-15)
    assert paired["final"]["clean_share"] == result["held_out"]["final"]["clean_share"]
    rows = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(len(rows))) and len(rows) >= 2
    # Killed after the first iterate: the same command resumes from it and goes on.
    (out / "history.jsonl").write_text(json.dumps(rows[0]) + "\n")
    (out / "result.json").unlink()
    assert main(args) == 0
    again = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert again[0] == rows[0] and again[-1]["iteration"] == 2
    # Another file's run there is refused; a folder that is not ours is never touched.
    capsys.readouterr()
    assert main([*args, "--set=objective.tracking=2.0"]) == 2
    assert "another file" in capsys.readouterr().err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    assert main(["tune", str(TUNE), "--out", str(mine), "--no-progress"]) == 2
    assert (mine / "notes.txt").read_text() == "keep"


def test_sensitivity_cli_table_agrees_with_finite_differences(tmp_path):
    out = tmp_path / "sens"
    params = '["robot.rho","robot.mass","settings.kp_line"]'
    args = ["sensitivity", str(SENS), "--out", str(out), "--no-progress"]
    args += ["--set=states.count=6", "--set=simulation.duration=1.0"]
    args += [f"--set=sensitivity.params={params}"]
    assert main(args) == 0
    data = json.loads((out / "sensitivity.json").read_text())
    rows = data["rows"]
    assert len(rows) == 5 * 3 and (out / "tornado.png").stat().st_size > 10_000
    assert "| metric |" in (out / "sensitivity.md").read_text()
    by = {(r["metric"], r["param"]): r for r in rows}
    # The recovery cost's derivatives w.r.t. the actuators and the gains, against central
    # differences through the same batch rollout (a cut path would give 0).
    for p in ("robot.rho", "robot.mass", "settings.kp_line"):
        row = by[("recovery_cost", p)]
        assert row["agree"] and abs(row["elasticity_fd"]) > 1e-4, row
        # rtol on the larger ones; 1e-5 absolute on a small one (kp_line: ~1e-3 since 0.3's
        # prescribed nominal motion, where the objective's jaggedness is ~1e-5).
        np.testing.assert_allclose(row["elasticity"], row["elasticity_fd"], rtol=1e-3, atol=1e-5)
    # The limits at the SP (at rest) do not depend on the line gains; the mass moves them.
    assert by[("a_max_at_sp", "settings.kp_line")]["elasticity"] == 0.0
    assert abs(by[("a_max_at_sp", "robot.mass")]["elasticity"]) > 1e-3


def test_readme_library_example_gradient_is_not_zero(capsys):
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## As a library", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    with jax.numpy_rank_promotion("allow"):  # the README's code, as a user runs it
        exec(compile(block, "README.md", "exec"), {})
    value, grad = (float(x) for x in capsys.readouterr().out.split())
    assert np.isfinite(value) and np.isfinite(grad) and abs(grad) > 1.0


def test_derivative_maps_match_finite_differences_and_are_nan_where_infeasible(tmp_path):
    from jaxcable.io.store import open_sweep
    from jaxcable.io.sweep_file import load_sweep
    from jaxcable.maps import compute
    from jaxcable.runs import run_sweep

    over = ["grid.x.num=13", "grid.y.num=9"]
    sf = load_sweep(ROOT / "sweeps" / "fig5_derivatives.toml", over)
    path = tmp_path / "d.zarr"
    run_sweep(sf.spec, path, progress=False)
    ds = open_sweep(path).load()
    assert {"d_a_min_d_rho", "d_a_max_d_c_max", "d_a_min_d_c_min"} <= set(ds.data_vars)
    ok = ds.feasible.values
    assert ok.any() and (~ok).any()
    for name in [v for v in ds.data_vars if v.startswith("d_a_")]:
        values = ds[name].values
        assert np.all(np.isnan(values[~ok])), name  # not a silent 0
        assert np.all(np.isfinite(values[ok])), name
    # Where the torque rows are active the drum radius and the pulling limit move the limits
    # (c_max, the pushing limit, is never active here: its derivative is 0 everywhere).
    for name in ("d_a_min_d_rho", "d_a_max_d_rho", "d_a_min_d_c_min", "d_a_max_d_c_min"):
        assert np.abs(ds[name].values[ok]).max() > 0.1, name
    # Against central differences of the limits themselves (the same sweep at rho +- h).
    h = 1e-7
    rho = float(np.asarray(sf.spec.robot.rho)[0])
    plus = load_sweep(ROOT / "sweeps" / "fig5_derivatives.toml", [*over, f"robot.rho={rho + h}"])
    minus = load_sweep(ROOT / "sweeps" / "fig5_derivatives.toml", [*over, f"robot.rho={rho - h}"])
    hi, lo = compute(plus.spec), compute(minus.spec)
    for limit in ("a_min", "a_max"):
        fd = (hi[limit].values - lo[limit].values) / (2 * h)
        ad = ds[f"d_{limit}_d_rho"].values
        both = ok & hi.feasible.values & lo.feasible.values
        np.testing.assert_allclose(ad[both], fd[both], rtol=1e-5, atol=1e-4)
    # Plotted like the limits.
    assert (
        main(["plot", str(path), "--var", "d_a_max_d_rho", "--out", str(tmp_path / "d.png")]) == 0
    )


def test_separable_gradient_of_two_cables_matches_finite_differences():
    """The safe poses of two cables (6 variables): the three-tangent gradient of a separable
    design (value_and_grad's default for SP-only designs: per-state Jacobians summed per
    cable, weighted through the mean and the CVaR) against central differences of the same
    compiled objective; the clean-share surrogate's kind parsed, a bad kind refused."""
    spec2 = load_tune(
        TUNE,
        [
            *SMALL,
            "states.count=6",
            "states.broken=[2, 3]",
            "safe_pose.position={2=[0.55, 1.0, 0.3], 3=[0.55, 0.6, 0.3]}",
            "design.sp.2.x={min=0.3,max=1.9}",
            "design.sp.2.y={min=0.3,max=1.2}",
            "design.sp.2.z={min=0.2,max=0.6}",
        ],
    )
    assert len(spec2.space.variables) == 6 and spec2.kind == "cost"
    vg = value_and_grad(spec2)
    x = np.asarray(spec2.space.initial)
    # (Through the session's program store: the per-state Jacobian of 6 states is the one the
    # first test compiled there.)
    with _kept():
        g = np.asarray(vg(jnp.asarray(x))[1])
        fd = _fd(lambda y: vg(jnp.asarray(y))[0], x, 1e-6)
    assert np.all(np.abs(fd) > 1e-4), fd  # every variable reaches the objective
    np.testing.assert_allclose(g, fd, rtol=1e-4)
    with pytest.raises(InputError, match="separable"):
        value_and_grad(load_tune(TUNE, [*SMALL, "design.robot.rho={min=0.02,max=0.08}"]), True)
    clean = load_tune(TUNE, [*SMALL, 'objective.kind="clean"', "objective.temperature=0.05"])
    assert (clean.kind, clean.temperature) == ("clean", 0.05)
    with pytest.raises(ConfigError, match=r"objective.kind.*'cost', 'clean'"):
        load_tune(TUNE, ['objective.kind="verdict"'])


# ------------------------------------------------------------------------------------ screen
# The tuner's screen, its optimiser status and its held-out verdict: the screen's table and
# choice by the training verdict, every start's optimiser status, the paired held-out verdict
# against the per-state rollouts, the batched verdict against one design at a time, and the
# refusal of held-out states that are training states.

# 4 candidates and the initial design, the best 2 refined by 2 iterations; batches of 6
# states (the held-out rollout's compiled shape).
SCREEN = [*SMALL, "optimizer.maxiter=2", "screen.refine=2", "run.chunk_states=6"]


def _key(m):
    """The verdict's order by hand: clean share up, then p95 down (NaN: the worst)."""
    p95 = m["recovery_time_p95_s"]
    return (m["clean_share"], -p95 if math.isfinite(p95) else -math.inf)


@pytest.fixture(scope="module")
def spec():
    return load_tune(TUNE, [*SCREEN, "screen.count=4"])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("screen") / "tune"
    args = ["tune", str(TUNE), "--out", str(out), "--no-progress", "--screen", "4"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main([*args, *(f"--set={s}" for s in SCREEN)]) == 0
    result = json.loads((out / "result.json").read_text())
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    return result, history, err.getvalue()


def test_screen_table_and_the_choice_follow_the_training_verdict(run, spec):
    result, history, _ = run
    table = result["screen"]["candidates"]
    assert len(table) == 5 and table[0]["x"] == spec.space.initial.tolist()
    np.testing.assert_allclose([c["x"] for c in table], candidates(spec.space, 4, 0))
    judged = [c for c in table if c["admissible"]]
    assert len(judged) >= 3
    for c in judged:
        assert 0 <= c["training_clean_share"] <= 1
        assert c["training"]["states"] == 6
    # The starts are the best 2 candidates by the verdict, best first.
    by_hand = sorted(judged, key=lambda c: (*(-k for k in _key(c["training"])), c["candidate"]))
    assert result["screen"]["starts"] == [c["candidate"] for c in by_hand[:2]]
    starts = result["starts"]
    assert [s["candidate"] for s in starts] == result["screen"]["starts"]
    for s in starts:
        assert s["x_initial"] == table[s["candidate"]]["x"]
        np.testing.assert_equal(s["training_initial"], table[s["candidate"]]["training"])
        opt = s["optimizer"]
        assert set(opt) >= {"success", "status", "message", "iterations", "evaluations"}
        assert opt["status"] in (0, 1, 2) and opt["success"] == (opt["status"] == 0)
        assert 1 <= opt["iterations"] <= 2 and opt["evaluations"] >= opt["iterations"]
        assert opt["message"]
        mine = [r for r in history if r["start"] == s["start"]]
        assert [r["iteration"] for r in mine] == list(range(len(mine)))
        assert mine[-1]["finished"] and mine[-1]["optimizer"] == opt
        assert s["objective_final"] == min(r["objective"] for r in mine)
    # The final design, by hand: a refined design replaces its start only where it recovers
    # more training states cleanly by a paired 95 % interval excluding 0; then the best start
    # by the training verdict (not the objective).
    options = []
    for s in starts:
        v_start, v_ref = verdicts(spec, np.asarray([s["x_initial"], s["x_final"]]), chunk_states=6)
        np.testing.assert_equal(verdict_metrics(v_ref), s["training_final"])
        sim = v_start.simulated & v_ref.simulated
        better = paired_difference(v_ref.clean, v_start.clean, mask=sim).lo > 0
        assert s["replaces_start"] == better
        options.append(
            (s, "refined" if better else "screened", verdict_metrics(v_ref if better else v_start))
        )
    i = max(range(len(options)), key=lambda i: (_key(options[i][2]), -i))
    best, design, verdict = options[i]
    chosen = result["chosen"]
    assert chosen["by"] == "training verdict" and "paired 95 %" in chosen["rule"]
    assert (chosen["start"], chosen["design"]) == (best["start"], design)
    assert result["x_final"] == best["x_final" if design == "refined" else "x_initial"]
    assert result["optimizer"] == best["optimizer"]
    np.testing.assert_equal(result["training"]["final"], verdict)
    np.testing.assert_equal(result["training"]["initial"], table[0]["training"])


def test_paired_held_out_verdict_matches_the_rollouts_state_by_state(run, spec):
    result, _, err = run
    held = result["held_out"]
    p = held["paired"]
    n = p["states"]
    assert n == 6 == held["initial"]["states"]
    gained, lost = p["not_to_clean"], p["clean_to_not"]
    assert gained["count"] == len(gained["states"]) and lost["count"] == len(lost["states"])
    assert p["both_clean"] + p["neither_clean"] + gained["count"] + lost["count"] == n
    assert p["difference"] == pytest.approx((gained["count"] - lost["count"]) / n, abs=1e-15)
    assert p["difference"] == pytest.approx(
        p["final"]["clean_share"] - p["initial"]["clean_share"], abs=1e-15
    )
    for label in ("initial", "final"):
        row = p[label]
        assert row["clean_share"] == held[label]["clean_share"] == row["clean"] / n
        lo, hi = row["clean_share_ci95"]
        assert 0 <= lo <= row["clean_share"] <= hi <= 1
        assert row["recovery_time_p95_s"] == held[label]["recovery_time_p95_s"]
    lo, hi = p["difference_ci95"]
    assert -1 <= lo <= p["difference"] <= hi <= 1
    # Against the per-state verdicts of the two designs, rolled out again.
    v0 = evaluate_states(spec, np.asarray(result["x_initial"]))
    v1 = evaluate_states(spec, np.asarray(result["x_final"]))
    assert lost["states"] == np.flatnonzero(v0.clean & ~v1.clean).tolist()
    assert gained["states"] == np.flatnonzero(~v0.clean & v1.clean).tolist()
    # Printed at the end: both designs and the paired difference.
    assert "held-out verdict, the same 6 states" in err
    assert f"{gained['count']} states not -> clean, {lost['count']} clean -> not" in err


def test_batched_verdict_equals_one_design_at_a_time(spec):
    xs = candidates(spec.space, 4, 0)[[0, 3]]  # two admissible designs (see the screen)
    batched = verdicts(spec, xs, chunk_states=6)
    for x, v in zip(xs, batched, strict=True):
        alone = evaluate_states(spec, x, spec.training)
        for a, b in zip(v, alone, strict=True):
            np.testing.assert_array_equal(a, b)
    # The two SPs give different verdicts on some state (each sample's own SP is used).
    assert any(not np.array_equal(a, b) for a, b in zip(*batched, strict=True))


def test_held_out_states_that_are_training_states_are_refused(tmp_path, spec):
    # The same seed: one clear line naming the key and the fix, nothing written.
    out = tmp_path / "t"
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["tune", str(TUNE), "--out", str(out), "--set=held_out.seed=21"])
    lines = [line for line in err.getvalue().splitlines() if "error:" in line]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err.getvalue()
    assert "held_out.seed=21" in lines[0] and "training states" in lines[0]
    assert "choose another seed" in lines[0] and not out.exists()
    # Another count with the same seed: the held-out states would begin with the training ones.
    with pytest.raises(ConfigError, match=r"held_out.seed=21.*begin with the training"):
        load_tune(TUNE, [*SMALL, "held_out.count=12", "held_out.seed=21"])
    with pytest.raises(ConfigError, match=r"\[held_out\] seed: is 22, the seed of the training"):
        load_tune(TUNE, [*SMALL, "states.seed=22"])  # the file's held-out seed is 22
    # Any shared state, however it came about: refused by the spec itself.
    part = spec.training.states.take([4, 2])
    assert shared_states(spec.training.states, part).tolist() == [0, 1]
    assert shared_states(spec.training.states, spec.held_out.states).size == 0
    held = dataclasses.replace(spec.held_out, states=part)
    with pytest.raises(InputError, match=r"2 of the 2 held-out states are training states"):
        TuneSpec(training=spec.training, held_out=held, space=spec.space)


def test_screen_flag_and_table_are_checked(tmp_path):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as stop:
        main(["tune", str(TUNE), "--out", str(tmp_path / "t"), "--screen", "-1"])
    assert stop.value.code == 2 and not (tmp_path / "t").exists()
    assert "--screen: expected an integer >= 0" in err.getvalue()
    with pytest.raises(ConfigError, match=r"screen.refine=0: expected an integer >= 1"):
        load_tune(TUNE, ["screen.refine=0"])
    with pytest.raises(ConfigError, match=r"\[screen\] unknown key"):
        load_tune(TUNE, ["screen.size=3"])


def test_ranking_by_clean_share_then_p95():
    def m(share, p95):
        return {"clean_share": share, "recovery_time_p95_s": p95}

    table = [m(0.5, 1.0), None, m(0.5, 0.8), m(0.75, 2.0), m(0.5, float("nan")), m(0.5, 0.8)]
    # Higher share first; at equal share the smaller p95; NaN p95 (none reached) worst among
    # equals; a tie keeps the earlier candidate; not admissible last.
    assert ranking(table) == [3, 2, 5, 0, 4, 1]
    assert rank_key(None) < rank_key(m(0.0, float("nan")))


def test_optimizer_reports_scipy_status():
    import jax

    target = jnp.array([0.3, 2.0])  # the second coordinate beyond the box: a bound is active
    vg = jax.jit(jax.value_and_grad(lambda x: jnp.sum((x - target) ** 2)))
    done = minimize_bounded(vg, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0], maxiter=30)
    assert done.success and done.status == 0 and "converged" in done.message
    np.testing.assert_allclose(done.last.x, [0.3, 1.0], atol=1e-6)
    assert done.iterations == done.last.iteration and done.evaluations >= done.iterations
    cut = minimize_bounded(vg, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0], maxiter=1)
    assert not cut.success and cut.status == 1 and cut.iterations == 1 and "limit" in cut.message
    again = minimize_bounded(vg, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0], maxiter=3, start=3)
    assert again.as_dict() == {
        "success": False,
        "status": 1,
        "message": "stopped: the start is at maxiter = 3",
        "iterations": 0,
        "evaluations": 0,
    }
    # A gradient of the wrong sign: the line search keeps shrinking its step. The cap on
    # evaluations holds inside it (SciPy's maxfun is checked between iterations only).
    calls = []

    def wrong(x):
        calls.append(1)
        value, grad = vg(x)
        return value, -grad

    capped = minimize_bounded(wrong, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0], maxiter=30, maxfun=3)
    assert len(calls) == 3 and capped.evaluations == 3 and capped.status == 1
    assert not capped.success and "maxfun = 3" in capped.message
    np.testing.assert_array_equal(capped.last.x, [0.5, 0.5])  # no step was accepted
    # A NaN gradient at the start: stopped there with the reason, not a search along NaN.
    calls.clear()

    def nan(x):
        calls.append(1)
        value, grad = vg(x)
        return value, grad.at[0].set(jnp.nan)

    stuck = minimize_bounded(nan, [0.5, 0.5], [0.0, 0.0], [1.0, 1.0], maxiter=30)
    assert len(calls) == 1 and stuck.evaluations == 1 and stuck.status == 2
    assert not stuck.success and "not finite at the start" in stuck.message


def test_verdict_times_are_nan_where_the_sp_was_not_reached(spec):
    v = verdicts(spec, spec.space.initial[None, :], chunk_states=6)[0]
    m = verdict_metrics(v)
    assert m["states"] == 6 and 0 <= m["clean_share"] <= m["reached_share"] <= 1
    t = v.recovery_time_s[v.reached_sp]
    assert np.all(np.isfinite(t)) and np.all(np.isnan(v.recovery_time_s[~v.reached_sp]))


def test_screen_of_robot_floats_rolls_out_one_design_at_a_time():
    act = load_tune(ROOT / "sweeps" / "tune_actuator.toml", [*SCREEN, "screen.count=2"])
    rec = run_screen(act)
    xs = rec["x"]
    assert xs.shape == (3, 3) and rec["chunk_states"] == 6
    assert np.all((xs >= act.space.lower) & (xs <= act.space.upper))
    assert rec["reasons"][0] is None and rec["order"][: len(rec["starts"])] == rec["starts"]
    # Candidate 0 (the initial design) as the held-out check rolls it out.
    alone = verdict_metrics(evaluate_states(act, xs[0], act.training))
    np.testing.assert_equal(rec["metrics"][0], alone)  # NaN p95 where no state reached


#: Two broken cables' safe poses (6 variables), 3 training and 3 held-out states per cable
#: (6 in all, the shapes of the tests above: the compiled programs are shared).
TWO = [
    *SCREEN,
    "states.count=6",
    "held_out.count=6",
    "states.broken=[2, 3]",
    "safe_pose.position={2=[0.55, 1.0, 0.3], 3=[0.55, 0.6, 0.3]}",
    "design.sp.2.x={min=0.3,max=1.9}",
    "design.sp.2.y={min=0.3,max=1.2}",
    "design.sp.2.z={min=0.2,max=0.6}",
    "optimizer.maxiter=1",
    "screen.refine=1",
]


def test_candidates_of_several_cables_cover_each_cable_box_as_its_own_sequence():
    """Several cables' SPs: each cable's block of the candidates is the 3-dimensional
    R-sequence in that cable's box (the same points as a screen of that cable alone), not a
    projection of one 6-dimensional sequence; one cable: the sequence of its variables."""
    spec2 = load_tune(TUNE, [*TWO, "screen.count=5"])
    xs = candidates(spec2.space, 7, 3)
    np.testing.assert_array_equal(xs[0], spec2.space.initial)
    u = quasi_random(7, 3, 3)
    lo, sc = spec2.space.lower, spec2.space.scale
    for c in ("2", "3"):
        var = [spec2.space.names.index(f"sp.{c}.{a}") for a in "xyz"]
        np.testing.assert_allclose(xs[1:, var], lo[var] + sc[var] * u, rtol=0, atol=1e-15)
    six = lo + sc * quasi_random(7, 6, 3)
    assert not np.allclose(xs[1:], six)  # not the 6-dimensional sequence
    one = load_tune(TUNE, SCREEN)
    np.testing.assert_array_equal(
        candidates(one.space, 7, 3)[1:], one.space.lower + one.space.scale * quasi_random(7, 3, 3)
    )


def test_the_screen_and_the_choice_go_per_cable_and_composites_are_exact(tmp_path):
    """Per cable: each cable's SP ranked on its own states, the composite start built from
    the per-cable best with a verdict assembled from theirs (equal to rolling it out), the
    final choice per cable, the held-out verdict paired per cable."""
    out = tmp_path / "two"
    args = ["tune", str(TUNE), "--out", str(out), "--no-progress", "--screen", "5"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main([*args, *(f"--set={s}" for s in TWO)]) == 0
    result = json.loads((out / "result.json").read_text())
    screen = json.loads((out / "screen.json").read_text())
    spec2 = load_tune(TUNE, [*TWO, "screen.count=5"])
    assert set(screen["per_cable"]) == {"2", "3"}
    table = result["screen"]["candidates"]
    assert len(table) == 6 + 1  # the initial design, 5 candidates, 1 composite
    comp = table[-1]
    picks = {c: screen["per_cable"][c]["order"][0] for c in ("2", "3")}
    assert comp["composite"] == picks and result["screen"]["starts"] == [6]
    for c, k in picks.items():  # each cable's best by hand, on that cable's states only
        rows = screen["per_cable"][c]["metrics"]
        best = max((i for i, m in enumerate(rows) if m), key=lambda i: (*rank_key(rows[i]), -i))
        assert k == best and rows[k]["states"] == 3
    x = np.asarray(comp["x"])
    for c in ("2", "3"):  # each cable's coordinates from its own pick
        var = [spec2.space.names.index(f"sp.{c}.{a}") for a in "xyz"]
        np.testing.assert_array_equal(x[var], np.asarray(table[picks[c]]["x"])[var])
    # Exact: the assembled verdict is the composite's own, rolled out.
    (v,) = verdicts(spec2, x[None], chunk_states=6)
    np.testing.assert_equal(verdict_metrics(v), comp["training"])
    # The final choice per cable, from the refined design and the screened start.
    assert result["chosen"]["by"].startswith("training verdict")
    held = result["held_out"]["per_cable"]
    assert set(held) == {"2", "3"}
    assert held["2"]["states"] + held["3"]["states"] == result["held_out"]["paired"]["states"]
    assert "  cable 3: " in err.getvalue()


def test_successive_halving_judges_the_finalists_on_every_training_state(tmp_path):
    """``[screen] states``: every candidate on a prefix of the training states (2 per cable
    here), the best ``finalists`` of each cable on all of them (3 per cable); the start is
    composed from the finalists' verdicts on all states (equal to rolling it out)."""
    out = tmp_path / "halving"
    args = ["tune", str(TUNE), "--out", str(out), "--no-progress", "--screen", "5"]
    halving = [*TWO, "screen.states=4", "screen.finalists=2"]
    with contextlib.redirect_stderr(io.StringIO()):
        assert main([*args, *(f"--set={s}" for s in halving)]) == 0
    screen = json.loads((out / "screen.json").read_text())
    spec2 = load_tune(TUNE, [*halving, "screen.count=5"])
    assert screen["screen_states"] == 4 and screen["initial_training"]["states"] == 6
    assert all(m is None or m["states"] == 4 for m in screen["metrics"][:6])
    for c in ("2", "3"):
        fin = screen["finalists"][c]
        assert len(fin) == 2 and all(f["training"]["states"] == 3 for f in fin)
        assert rank_key(fin[0]["training"]) >= rank_key(fin[1]["training"])
        # the finalists are the cable's best 2 on the prefix
        assert {f["candidate"] for f in fin} == set(screen["per_cable"][c]["order"][:2])
        assert screen["composite"][-1][c] == fin[0]["candidate"]
    x = np.asarray(screen["x"][-1])
    (v,) = verdicts(spec2, x[None], chunk_states=6)
    np.testing.assert_equal(verdict_metrics(v), screen["metrics"][-1])
    assert screen["metrics"][-1]["states"] == 6


def test_with_a_size_cost_the_verdict_is_the_clean_share_less_the_size():
    """An actuator design on the clean-share surrogate with a size weight: the screen ranks
    by clean share less size cost, and a refined design that recovers the same states with a
    smaller motor replaces its start (the paired interval's lower end plus the size saved is
    above 0); without the sizes it would not (no more states clean)."""
    from jaxcable.design.tune import Verdict, scored, scores_size, size_of
    from jaxcable.io.design_runs import choose

    act = load_tune(ROOT / "sweeps" / "tune_actuator.toml", ["states.count=400"])
    assert act.kind == "clean" and act.size_torque > 0 and scores_size(act)
    assert not scores_size(load_tune(ROOT / "sweeps" / "tune_actuator.toml", SMALL))
    big, small = np.array([0.04, 4.0, -4.0]), np.array([0.04, 0.5, -0.5])
    np.testing.assert_allclose(
        [size_of(act, big), size_of(act, small)], np.array([8, 1]) * act.size_torque
    )
    n = act.training.states.n
    sim = np.asarray(act.training.states.in_workspace, bool)
    rng = np.random.default_rng(0)

    def verdict(clean):
        clean = clean & sim
        t = np.where(clean, 1.0, np.nan)
        return Verdict(sim, clean, clean, t, np.zeros(n, bool))

    same = rng.random(n) < 0.8
    v_big, v_small = verdict(same), verdict(same)
    m = scored(act, verdict_metrics(v_big), big)
    assert m["score"] == pytest.approx(m["clean_share"] - 8 * act.size_torque)
    # The same states clean, 7 N m less torque range: replaces its start with the sizes only.
    lo = paired_difference(v_small.clean, v_big.clean, mask=sim).lo
    assert lo < 0 < lo + 7 * act.size_torque
    sized = choose(act, {0: v_small}, [v_big], {0: small}, [big])
    assert sized["replaces"] == [True] and sized["design"] == "refined"
    plain = choose(act, {0: v_small}, [v_big])
    assert plain["replaces"] == [False] and plain["design"] == "screened"
    # Two starts, no refinement: the smaller motor with 2 states fewer clean ranks first.
    fewer = same.copy()
    fewer[np.flatnonzero(same & sim)[:2]] = False
    two = choose(act, {}, [verdict(same), verdict(fewer)], {}, [big, small])
    assert two["start"] == 1
    assert choose(act, {}, [verdict(same), verdict(fewer)])["start"] == 0
