"""Design with gradients: every objective's gradient against central finite differences
(float64), NaN gradients at infeasible points of the limits, the SP margin against the
residual workspace, the tuning and sensitivity commands (files, resume, refusal)."""

import json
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
from jaxcable.errors import ConfigError, InputError
from jaxcable.io.design_file import load_sensitivity, load_tune
from jaxcable.limits import accel_limits, static_equilibrium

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
def spec():
    # The tuning of the CLI test below (the same compiled gradient: the cache serves it).
    return load_tune(TUNE, [*SMALL, "optimizer.maxiter=2"])


def test_recovery_objective_gradient_matches_finite_differences(spec):
    vg = value_and_grad(spec)

    def f(x):  # the objective's value, from the same compiled program
        return vg(jnp.asarray(x))[0]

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

    def f(p):  # the SP and the drum radius
        return braking_margin(paper_robot(rho=p[3]), r, v, sp.at[:, :].set(p[:3]), broken)

    for p in (np.array([0.55, 0.6, 0.3, 0.04]), np.array([0.7, 0.5, 0.35, 0.05])):
        g = np.asarray(jax.jacfwd(f)(jnp.asarray(p)))
        fd = _fd(f, p, 1e-6)
        assert np.all(np.isfinite(g)) and np.abs(fd).max() > 1e-2
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)
    # An infeasible point on a line: the value and the gradient are NaN, not a silent 0.
    far = jnp.array([[2.2, -1.0, 0.3]])
    fast = jnp.array([[2.0, 0.0, 0.0]])
    g = jax.jacfwd(lambda p: braking_margin(paper_robot(rho=p), far, fast, sp[:1], broken[:1]))(
        0.04
    )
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
