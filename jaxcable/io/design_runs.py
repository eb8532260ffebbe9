r"""Design runs into a folder: ``jaxcable tune`` (history of every iterate, resumable; the
result with the held-out verdict) and ``jaxcable sensitivity`` (the elasticity table).

A run folder is ours when it holds ``jaxcable-design.json`` (the run's kind and the
fingerprint of its file): the same run resumes in it; another run is refused unless
``overwrite`` (which replaces our files only); a non-empty folder that is not ours is never
touched.

A tuning run is staged: the screen (``spec.screen`` candidates judged by their training
verdict, :mod:`jaxcable.design.screen`; skipped when 0), then L-BFGS-B from each of the best
``spec.refine`` screened designs (without a screen: one start, the initial design), then the
choice (with a screen: the best training verdict among the refined designs and their
screened starts; without: the best iterate by the objective, as before the screen existed),
then the held-out verdict of the initial and the chosen design on the same held-out states
(:func:`~jaxcable.design.tune.paired_verdict`). Each stage reports one line to ``progress``.

Files of a tuning run: ``history.jsonl`` (one JSON object per iterate: ``start``,
``iteration``, ``x``, ``params``, ``objective``, ``grad_norm``, ``step``, ``seconds``; the last
iterate of a start also ``finished`` and ``optimizer``), ``screen.json`` (the screen, kept for
a resume), ``result.json`` (``params_initial``, ``params_final``, ``objective_initial``,
``objective_final``, ``iterations``, ``optimizer`` (``success``, ``status``, ``message``,
``iterations``, ``evaluations``) of the chosen start, ``starts`` (every start: its initial and
final params, objective and optimizer status), ``chosen``, ``screen`` (every candidate:
params, training clean share, p95), ``training``, ``held_out`` (``initial``, ``final`` and
``paired``), ...), and ``tune.toml`` (the file's text). Of a sensitivity run:
``sensitivity.csv``, ``sensitivity.md``, ``sensitivity.json``.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxcable import stats
from jaxcable._version import __version__
from jaxcable.design.optimize import minimize_bounded
from jaxcable.design.screen import (
    cable_variables,
    compose,
    per_cable_metrics,
    ranking,
    run_screen,
)
from jaxcable.design.sensitivity import Sensitivity, elasticities
from jaxcable.design.tune import (
    TuneSpec,
    Verdict,
    admissible,
    evaluate_states,
    objective,
    paired_verdict,
    scored,
    scores_size,
    size_of,
    value_and_grad,
    verdict_metrics,
    verdicts,
)
from jaxcable.errors import StoreError

__all__ = [
    "MARKER",
    "check_run_dir",
    "params_dict",
    "run_tune",
    "run_sensitivity",
    "sensitivity_markdown",
]

MARKER = "jaxcable-design.json"
_FILES = {
    "tune": ("history.jsonl", "result.json", "tune.toml", "screen.json"),
    "sensitivity": ("sensitivity.csv", "sensitivity.md", "sensitivity.json", "tornado.png"),
}


def _fingerprint(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_run_dir(path: str | Path, kind: str, text: str, *, overwrite: bool = False) -> str:
    r"""Check (before any work) that ``path`` can hold a ``kind`` run of the file ``text``;
    returns ``"new"``, ``"resume"`` or ``"replace"``. Raises
    :class:`~jaxcable.errors.StoreError` otherwise."""
    path = Path(path)
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise StoreError(
                    f"{path}: {parent} is a file, not a folder",
                    fix="choose another path",
                    cli_fix="choose another --out",
                )
            break
    if path.exists() and not path.is_dir():
        raise StoreError(
            f"{path}: is a file, not a folder; refusing to replace it",
            fix="choose another path",
            cli_fix="choose another --out",
        )
    if not path.exists() or not any(path.iterdir()):
        return "new"
    marker = path / MARKER
    if not marker.is_file():
        raise StoreError(
            f"{path}: exists and is not a jaxcable {kind} folder; refusing to touch it",
            fix="choose another path",
            cli_fix="choose another --out",
        )
    try:
        info = json.loads(marker.read_text())
    except (OSError, ValueError):
        info = {}
    ours = set(_FILES.get(info.get("kind"), ())) | {MARKER}
    foreign = sorted(p.name for p in path.iterdir() if p.name not in ours)
    if foreign:
        raise StoreError(
            f"{path}: a jaxcable folder that also holds {foreign}; refusing to touch it",
            fix="move those files out or choose another path",
            cli_fix="move those files out or choose another --out",
        )
    if info.get("kind") == kind and info.get("fingerprint") == _fingerprint(text):
        return "resume"
    if not overwrite:
        what = info.get("name", "another run")
        raise StoreError(
            f"{path}: holds the {info.get('kind', '?')} run {what!r} of another file",
            fix="pass overwrite=True to replace it, or choose another path",
            cli_fix="pass --overwrite to replace it, or choose another --out",
        )
    return "replace"


def _claim(path: Path, kind: str, name: str, text: str, state: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    if state == "replace":
        for f in (*_FILES[kind], *(x for k in _FILES.values() for x in k)):
            (path / f).unlink(missing_ok=True)
    (path / MARKER).write_text(
        json.dumps(
            {
                "kind": kind,
                "name": name,
                "fingerprint": _fingerprint(text),
                "version": __version__,
            },
            indent=1,
        )
    )


def params_dict(spec: TuneSpec, x) -> dict:
    r"""The design ``x`` as ``{"sp": {"3": [x, y, z]}, "robot": {...}, "settings": {...}}``
    (1-based cable keys; only what the design sets)."""
    settings0 = spec.training.settings_at(spec.planning, {})
    robot, settings, sp = spec.space.apply(
        jnp.asarray(x, float), spec.training.robot, settings0, spec.training.sp
    )
    out: dict = {}
    for v in spec.space.variables:
        kind, *rest = v.name.split(".")
        if kind == "sp":
            b = int(rest[0]) - 1
            out.setdefault("sp", {})[rest[0]] = np.asarray(sp[b], float).round(9).tolist()
        elif kind == "robot":
            out.setdefault("robot", {})[rest[0]] = float(
                np.asarray(getattr(robot, rest[0])).reshape(-1)[0]
            )
        else:
            out.setdefault("settings", {})[rest[0]] = float(getattr(settings, rest[0]))
    return out


def _history(path: Path) -> list[dict]:
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:  # a line cut by a kill: the iterate is computed again
                break
    return rows


def _screen(spec: TuneSpec, out: Path, state: str, say) -> dict:
    r"""The screen's record (``screen.json``): computed, or read back when resuming."""
    path = out / "screen.json"
    if state == "resume" and path.is_file():
        try:
            rec = json.loads(path.read_text())
            rec["x"] = np.asarray(rec["x"], float)
            say(f"{spec.name}: screen read back from {path}")
            return rec
        except (OSError, ValueError, KeyError):  # cut by a kill: screened again
            pass
    rec = run_screen(spec, progress=say)
    judged = sum(m is not None for m in rec["metrics"])
    if rec.get("per_cable"):  # a candidate counts where one of its cables' SPs was judged
        tabs = [tab["metrics"] for tab in rec["per_cable"].values()]
        judged = sum(any(t[i] is not None for t in tabs) for i in range(len(tabs[0])))
        for c, tab in rec["per_cable"].items():
            best = tab["order"][0]
            say(
                f"{spec.name}: screen, cable {c}: {sum(m is not None for m in tab['metrics'])} "
                f"admissible SPs, best {_share(tab['metrics'][best])} (candidate {best}), the "
                f"initial SP {_share(tab['metrics'][0])}"
            )
    say(
        f"{spec.name}: screen done in {rec['seconds']:.1f} s: {judged} designs judged, "
        f"best training clean share {_share(rec['metrics'][rec['order'][0]])} (candidate "
        f"{rec['order'][0]}; the initial design: {_share(rec['metrics'][0])}); refining "
        f"candidates {rec['starts']}"
    )
    path.write_text(json.dumps({**rec, "x": rec["x"].tolist()}) + "\n")
    return rec


def _share(m: dict | None) -> str:
    if m is None:
        return "not admissible"
    if "score" in m:  # the clean share less the size cost (design.tune.scored)
        return (
            f"{100 * m['clean_share']:.1f} % less size {100 * m['size_cost']:.1f} = score "
            f"{100 * m['score']:.1f}"
        )
    return f"{100 * m['clean_share']:.1f} %"


def _refine(
    spec: TuneSpec, vg, k: int, starts: int, x_start, rows: list, hist_path: Path, say
) -> dict:
    r"""L-BFGS-B from ``x_start`` (start ``k`` of ``starts``), its iterates appended to
    ``rows`` and to ``history.jsonl`` (``start`` = ``k``); resumes from the start's last
    recorded iterate. Returns ``{"rows": [...], "optimizer": {...}}``."""
    mine = [r for r in rows if r.get("start", 0) == k]
    if mine and mine[-1].get("finished"):
        return {"rows": mine, "optimizer": mine[-1].get("optimizer")}
    start_x = np.asarray(mine[-1]["x"]) if mine else np.asarray(x_start, float)
    start = mine[-1]["iteration"] if mine else 0
    label = f"start {k + 1}/{starts}, " if starts > 1 else ""
    if mine:
        say(f"{spec.name}: {label}resuming at iteration {start} of {spec.maxiter}")
    say(
        f"{spec.name}: {label}{len(spec.space.variables)} design variable(s) "
        f"{list(spec.space.names)} from {np.round(start_x, 4).tolist()}, "
        f"{int(spec.training.states.in_workspace.sum())} training states; L-BFGS-B with "
        "forward-mode gradients through the batch rollout (compiled once)"
    )
    clock = [time.perf_counter()]

    def record(it) -> None:
        now = time.perf_counter()
        if mine and it.iteration == start:  # the resumed start is already recorded
            clock[0] = now
            return
        row = {
            "start": k,
            "iteration": it.iteration,
            "x": it.x.tolist(),
            "params": params_dict(spec, it.x),
            "objective": it.value,
            "grad_norm": it.grad_norm,
            "step": it.step,
            "evaluations": it.evaluations,
            "seconds": now - clock[0],
        }
        clock[0] = now
        rows.append(row)
        mine.append(row)
        with hist_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        say(
            f"{label}iteration {it.iteration:3d}/{spec.maxiter}: objective {it.value:.6g}, "
            f"|projected gradient| {it.grad_norm:.3g}, step {it.step:.3g} "
            f"({row['seconds']:.1f} s)"
        )

    outcome = minimize_bounded(
        vg,
        start_x,
        spec.space.lower,
        spec.space.upper,
        maxiter=spec.maxiter,
        maxfun=spec.maxfun or None,
        start=start,
        on_iterate=record,
    )
    info = outcome.as_dict()
    if start:
        info["resumed_at_iteration"] = start
    mine[-1]["finished"] = True  # the same dict as in rows
    mine[-1]["optimizer"] = info
    hist_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    say(f"{spec.name}: {label}{outcome.message}")
    return {"rows": mine, "optimizer": info}


def _better(a: Verdict, b: Verdict, mask: np.ndarray, gain: float = 0.0) -> bool:
    """Whether ``a`` recovers more of the states ``mask`` cleanly than ``b``, by Newcombe's
    paired 95 % interval of the difference (its lower end above 0); ``gain``: what ``a`` saves
    in size cost over ``b`` (exact: a function of the design), added to the difference."""
    sim = np.asarray(a.simulated, bool) & np.asarray(b.simulated, bool) & mask
    if not sim.any():
        return False
    d = stats.paired_difference(np.asarray(a.clean), np.asarray(b.clean), mask=sim)
    return d.lo + gain > 0


def choose(
    spec: TuneSpec,
    v_ref: dict[int, Verdict],
    v_start: list[Verdict],
    x_ref: dict | None = None,
    x_start: list | None = None,
) -> dict:
    r"""The final design from the refined designs (``v_ref``: start -> its training verdict;
    admissible ones only) and the screened starts (``v_start``), by the training verdict.

    **A refined design replaces its start only where it recovers more training states
    cleanly by a paired 95 % interval that excludes 0** (:func:`jaxcable.stats.
    paired_difference`): both were chosen on the training states (the start by the screen,
    the refined design by the objective), so a point or two more there is as likely the
    winner's curse as a better design. Among the starts so decided, the best by
    :func:`~jaxcable.design.screen.ranking`. Per cable (a separable design,
    :func:`~jaxcable.design.screen.cable_variables`), each cable decides on its own states.

    Returns ``{"replaces": [per start: bool, or {cable: bool}], "start", "design",
    "picks"}``: one design (``picks`` None; ``design`` ``"refined"`` or ``"screened"``), or
    per cable (``design`` ``"composed"``, ``picks``: ``{cable: (pool index, label)}``, the
    pool being the admissible refined designs in start order, then the starts).

    Where the verdict counts the size cost (:func:`~jaxcable.design.tune.scores_size`; the
    designs ``x_ref``, ``x_start`` given), the score (clean share less size cost) stands for
    the clean share: a refined design replaces its start where the interval's lower end plus
    the size it saves is above 0, and the starts are ranked by score."""
    cables = cable_variables(spec)
    sized = scores_size(spec) and x_ref is not None and x_start is not None
    size_ref = {k: size_of(spec, x) for k, x in x_ref.items()} if sized else {}
    size_start = [size_of(spec, x) for x in x_start] if sized else [0.0] * len(v_start)
    broken = np.asarray(spec.training.states.broken)
    groups = {b: broken == b for b in cables} or {None: np.ones(broken.shape, bool)}
    ref_keys = sorted(v_ref)
    n_ref = len(ref_keys)
    replaces = {g: [False] * len(v_start) for g in groups}
    picks = {}
    for g, mask in groups.items():
        options = []  # (pool index, label, verdict) of each start as decided
        for k, vs in enumerate(v_start):
            gain = size_start[k] - size_ref.get(k, size_start[k])
            if k in v_ref and _better(v_ref[k], vs, mask, gain):
                options.append((ref_keys.index(k), f"refined {k}", v_ref[k], size_ref.get(k)))
                replaces[g][k] = True
            else:
                options.append((n_ref + k, f"screened {k}", vs, size_start[k]))
        table = []
        for _, _, v, size in options:
            m = verdict_metrics(v._replace(simulated=np.asarray(v.simulated, bool) & mask))
            if sized:
                m = {**m, "size_cost": size, "score": m["clean_share"] - size}
            table.append(m)
        i, label, _, _ = options[ranking(table)[0]]
        picks[g] = (i, label)
    if not cables:
        design, k = picks[None][1].split()
        return {"replaces": replaces[None], "start": int(k), "design": design, "picks": None}
    per = [{str(b + 1): replaces[b][k] for b in cables} for k in range(len(v_start))]
    return {"replaces": per, "start": None, "design": "composed", "picks": picks}


def run_tune(
    spec: TuneSpec,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    r"""Tune ``spec`` into the folder ``out`` (see the module docstring); resumes from the
    screen (``screen.json``) and the last iterate of each start in ``out/history.jsonl``.
    Returns the result dict (also ``result.json``)."""
    out = Path(out)
    say = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    state = check_run_dir(out, "tune", spec.text, overwrite=overwrite)
    _claim(out, "tune", spec.name, spec.text, state)
    (out / "tune.toml").write_text(spec.text)
    hist_path = out / "history.jsonl"
    rows = _history(hist_path) if state == "resume" else []
    if rows:  # drop a cut last line
        hist_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    t_start = time.perf_counter()
    x0 = spec.space.initial
    screen = _screen(spec, out, state, say) if spec.screen else None
    cands = [None] if screen is None else list(screen["starts"])
    xs = [x0 if c is None else np.asarray(screen["x"][c]) for c in cands]
    vg = value_and_grad(spec)
    runs = [_refine(spec, vg, k, len(xs), x, rows, hist_path, say) for k, x in enumerate(xs)]
    bests = [min(r["rows"], key=lambda row: row["objective"]) for r in runs]
    finals = [np.asarray(b["x"]) for b in bests]
    training, point, final_v = None, "refined", None
    if screen is None:  # one start: its best iterate by the objective (as before the screen)
        chosen, by = 0, "objective"
    else:  # the refined designs and their screened starts, judged by the training verdict
        say(f"{spec.name}: {len(finals)} refined design(s) judged on the training states")
        reasons = [admissible(spec, x) for x in finals]
        ok = [k for k, r in enumerate(reasons) if r is None]
        # The refined designs and their starts rolled out again, state by state (the paired
        # rule below compares them on the same states).
        pool_x = [finals[k] for k in ok] + xs
        vs = verdicts(spec, np.stack(pool_x), chunk_states=screen["chunk_states"])
        v_ref = dict(zip(ok, vs[: len(ok)], strict=True))
        v_start = vs[len(ok) :]
        metrics: list[dict | None] = [None] * len(finals)
        for k, v in v_ref.items():
            metrics[k] = scored(spec, verdict_metrics(v), finals[k])
        for k, r in enumerate(runs):
            r["training"], r["reason"] = metrics[k], reasons[k]
        choice = choose(spec, v_ref, v_start, {k: finals[k] for k in ok}, xs)
        composed = None
        for k, r in enumerate(runs):
            r["replaces_start"] = choice["replaces"][k]
        if choice["picks"] is None:  # one design chosen whole
            chosen, point = choice["start"], choice["design"]
            by = "training verdict"
            final_v = v_ref[chosen] if point == "refined" else v_start[chosen]
        else:  # per cable
            x_c, final_v = compose(
                spec, pool_x, vs, {b: i for b, (i, _) in choice["picks"].items()}
            )
            composed = {
                "x": x_c,
                "picks": {str(b + 1): label for b, (_, label) in choice["picks"].items()},
            }
            chosen, point, by = 0, "composed", "training verdict per cable"
        initial = screen.get("initial_training", screen["metrics"][0])
        training = {"initial": initial, "final": verdict_metrics(final_v)}
    # The chosen design: a start's best iterate, or (screened) its first.
    if point == "composed":
        x_final, values = np.asarray(composed["x"]), {}
    else:
        last = bests[chosen] if point == "refined" else runs[chosen]["rows"][0]
        x_final, values = np.asarray(last["x"]), {"final": last["objective"]}
    parts = {}
    for label, x in (("initial", x0), ("final", x_final)):
        value, p = objective(spec, jnp.asarray(x))
        parts[label] = {k: float(p[k]) for k in ("recovery", "sp_penalty", "size")}
        values.setdefault(label, float(value))
    if cands[0] in (None, 0):  # x0 started a run: its value as the optimiser saw it
        values["initial"] = runs[0]["rows"][0]["objective"]
    n_held = int(spec.held_out.states.in_workspace.sum())
    say(f"{spec.name}: held-out check, {n_held} states x 2 designs by full batch rollouts")
    v0 = evaluate_states(spec, x0)
    v1 = v0 if np.array_equal(x_final, x0) else evaluate_states(spec, x_final)
    held = {
        "initial": verdict_metrics(v0),
        "final": verdict_metrics(v1),
        "paired": paired_verdict(v0, v1),
    }
    if scores_size(spec):  # the verdict is the clean share less the size cost: both
        held["size_cost"] = {"initial": size_of(spec, x0), "final": size_of(spec, x_final)}
        held["score"] = {
            k: held[k]["clean_share"] - held["size_cost"][k] for k in ("initial", "final")
        }
    if cable_variables(spec):  # the paired verdict of each cable on its own states
        broken = np.asarray(spec.held_out.states.broken)
        held["per_cable"] = {
            str(b + 1): paired_verdict(
                v0._replace(simulated=np.asarray(v0.simulated) & (broken == b)),
                v1._replace(simulated=np.asarray(v1.simulated) & (broken == b)),
            )
            for b in cable_variables(spec)
        }
    starts = []
    for k, (r, b, c) in enumerate(zip(runs, bests, cands, strict=True)):
        first = r["rows"][0]
        row = {
            "start": k,
            "candidate": c,
            "x_initial": first["x"],
            "params_initial": first["params"],
            "objective_initial": first["objective"],
            "x_final": b["x"],
            "params_final": b["params"],
            "objective_final": b["objective"],
            "iterations": r["rows"][-1]["iteration"],
            "best_iteration": b["iteration"],
            "optimizer": r["optimizer"],
        }
        if screen is not None:
            row["training_initial"] = screen["metrics"][c]
            row["training_final"] = r["training"]
            row["not_admissible"] = r["reason"]
            row["replaces_start"] = r["replaces_start"]
        starts.append(row)
    result = {
        "name": spec.name,
        "version": __version__,
        "variables": list(spec.space.names),
        "params_initial": params_dict(spec, x0),
        "params_final": params_dict(spec, x_final),
        "x_initial": x0.tolist(),
        "x_final": np.asarray(x_final).tolist(),
        "objective_initial": values["initial"],
        "objective_final": values["final"],
        "objective_parts": parts,
        "iterations": starts[chosen]["iterations"],
        "best_iteration": starts[chosen]["best_iteration"],
        "optimizer": runs[chosen]["optimizer"],
        "starts": starts,
        "chosen": {
            "start": chosen,
            "candidate": cands[chosen],
            "design": point,
            "by": by,
            **({} if point != "composed" else {"picks": composed["picks"]}),
            **(
                {}
                if screen is None
                else {
                    "rule": "a refined design replaces its start only where it recovers more "
                    "training states cleanly by a paired 95 % interval that excludes 0 "
                    "(Newcombe); then the best start by the training verdict"
                }
            ),
        },
        "training_per_cable": None
        if screen is None or not cable_variables(spec)
        else {
            str(b + 1): {
                "initial": (screen.get("initial_per_cable") or {}).get(str(b + 1))
                or screen["per_cable"][str(b + 1)]["metrics"][0],
                "final": m,
            }
            for b, m in per_cable_metrics(spec, final_v).items()
        },
        "screen": None if screen is None else _screen_table(spec, screen),
        "training_states": int(spec.training.states.in_workspace.sum()),
        "training": training,
        "held_out": held,
        "seconds": time.perf_counter() - t_start,
    }
    (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _screen_table(spec: TuneSpec, screen: dict) -> dict:
    """The screen for ``result.json``: every candidate with its params and training verdict."""
    rows, comp = [], screen.get("composite") or []
    for i, x in enumerate(np.asarray(screen["x"], float)):
        m = screen["metrics"][i]
        rows.append(
            {
                "candidate": i,
                "x": x.tolist(),
                "params": params_dict(spec, x),
                "admissible": screen["reasons"][i] is None,
                "not_admissible": screen["reasons"][i],
                "training_clean_share": None if m is None else m["clean_share"],
                "training_recovery_time_p95_s": None if m is None else m["recovery_time_p95_s"],
                "training": m,
                "composite": comp[i] if i < len(comp) else None,
            }
        )
    return {
        "count": spec.screen,
        "refine": spec.refine,
        "seed": spec.screen_seed,
        "states": screen.get("screen_states"),
        "finalists": screen.get("finalists"),
        "ranked_by": "training clean share, then the smaller recovery time p95",
        "order": list(screen["order"]),
        "starts": list(screen["starts"]),
        "seconds": screen["seconds"],
        "candidates": rows,
    }


def sensitivity_markdown(sens: Sensitivity, top: int | None = None) -> str:
    """The elasticity table in Markdown (``top`` rows per metric)."""
    lines = [
        "| metric | value | parameter | elasticity (forward mode) | central FD | agree |",
        "|---|---|---|---|---|---|",
    ]
    per: dict[str, int] = {}
    for row in sens.rows():
        per[row["metric"]] = per.get(row["metric"], 0) + 1
        if top is not None and per[row["metric"]] > top:
            continue
        value = float(sens.values[sens.metrics.index(row["metric"])])
        lines.append(
            f"| {row['metric']} | {value:.4g} | `{row['param']}` | {row['elasticity']:+.4f} | "
            f"{row['elasticity_fd']:+.4f} | {'yes' if row['agree'] else '**no**'} |"
        )
    return "\n".join(lines) + "\n"


def run_sensitivity(
    sf, out: str | Path, *, overwrite: bool = False, progress: Callable[[str], None] | None = None
) -> Sensitivity:
    r"""The elasticities of a :class:`~jaxcable.io.design_file.SensitivityFile` into ``out``
    (``sensitivity.csv``, ``.md``, ``.json``); returns the
    :class:`~jaxcable.design.sensitivity.Sensitivity`."""
    out = Path(out)
    study = sf.study
    state = check_run_dir(out, "sensitivity", study.text, overwrite=overwrite)
    _claim(out, "sensitivity", study.name, study.text, state)
    run = np.flatnonzero(study.states.in_workspace)
    cases = study.states.take(run).cases()
    settings = study.settings_at(study.planning[0], {})
    sens = elasticities(
        study.robot, cases, settings, sf.params, weights=sf.weights, h=sf.h, progress=progress
    )
    rows = sens.rows()
    with (out / "sensitivity.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "sensitivity.md").write_text(sensitivity_markdown(sens))
    (out / "sensitivity.json").write_text(
        json.dumps(
            {
                "name": study.name,
                "states": int(len(run)),
                "h": sens.h,
                "values": dict(zip(sens.metrics, sens.values.tolist(), strict=True)),
                "rows": rows,
            },
            indent=1,
        )
        + "\n"
    )
    return sens
