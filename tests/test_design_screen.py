"""The tuner's screen, its optimiser status and its held-out verdict: the screen's table and
choice by the training verdict, every start's optimiser status, the paired held-out verdict
against the per-state rollouts, the batched verdict against one design at a time, and the
refusal of held-out states that are training states.

The problem is the one of tests/test_design.py (6 training and 6 held-out states, 1 s): the
same compiled gradient and rollout (the session's compilation cache serves them)."""

import contextlib
import dataclasses
import io
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcable.cli import main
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
from jaxcable.io.design_file import load_tune
from jaxcable.stats import paired_difference
from jaxcable.studies.states import quasi_random

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "sweeps" / "tune_safe_pose.toml"
SMALL = [
    "states.count=6",
    "held_out.count=6",
    "simulation.duration=1.0",
    "screen.count=0",
    'objective.kind="cost"',  # the smooth cost: 6 clean states give the surrogate no slope
]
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
