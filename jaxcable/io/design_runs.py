r"""Design runs into a folder: ``jaxcable tune`` (history of every iterate, resumable; the
result with the held-out verdict) and ``jaxcable sensitivity`` (the elasticity table).

A run folder is ours when it holds ``jaxcable-design.json`` (the run's kind and the
fingerprint of its file): the same run resumes in it; another run is refused unless
``overwrite`` (which replaces our files only); a non-empty folder that is not ours is never
touched.

Files of a tuning run: ``history.jsonl`` (one JSON object per iterate: ``iteration``, ``x``,
``params``, ``objective``, ``grad_norm``, ``step``, ``seconds``), ``result.json``
(``params_initial``, ``params_final``, ``objective_initial``, ``objective_final``,
``iterations``, ``held_out`` with the initial and the final design's clean share and recovery
time p50 / p95 by full batch rollouts, ...), and ``tune.toml`` (the file's text). Of a
sensitivity run: ``sensitivity.csv``, ``sensitivity.md``, ``sensitivity.json``.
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

from jaxcable._version import __version__
from jaxcable.design.optimize import minimize_bounded
from jaxcable.design.sensitivity import Sensitivity, elasticities
from jaxcable.design.tune import TuneSpec, evaluate, objective, value_and_grad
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
    "tune": ("history.jsonl", "result.json", "tune.toml"),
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


def run_tune(
    spec: TuneSpec,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    r"""Tune ``spec`` into the folder ``out`` (see the module docstring); resumes from the
    last iterate in ``out/history.jsonl``. Returns the result dict (also ``result.json``)."""
    out = Path(out)
    say = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    state = check_run_dir(out, "tune", spec.text, overwrite=overwrite)
    _claim(out, "tune", spec.name, spec.text, state)
    (out / "tune.toml").write_text(spec.text)
    hist_path = out / "history.jsonl"
    rows = _history(hist_path) if state == "resume" else []
    if rows:  # drop a cut last line
        hist_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    vg = value_and_grad(spec)
    x0 = spec.space.initial
    done = bool(rows) and (rows[-1]["iteration"] >= spec.maxiter or rows[-1].get("finished"))
    t_start = time.perf_counter()
    if not done:
        start_x = np.asarray(rows[-1]["x"]) if rows else x0
        start = rows[-1]["iteration"] if rows else 0
        if rows:
            say(f"{spec.name}: resuming at iteration {start} of {spec.maxiter}")
        say(
            f"{spec.name}: {len(spec.space.variables)} design variable(s) "
            f"{list(spec.space.names)}, {int(spec.training.states.in_workspace.sum())} training "
            f"states; compiling the gradient (forward mode through the batch rollout)"
        )
        clock = [time.perf_counter()]

        def record(it) -> None:
            now = time.perf_counter()
            if rows and it.iteration == start:  # the resumed start is already recorded
                clock[0] = now
                return
            row = {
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
            with hist_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            say(
                f"iteration {it.iteration:3d}/{spec.maxiter}: objective {it.value:.6g}, "
                f"|projected gradient| {it.grad_norm:.3g}, step {it.step:.3g} "
                f"({row['seconds']:.1f} s)"
            )

        minimize_bounded(
            vg,
            start_x,
            spec.space.lower,
            spec.space.upper,
            maxiter=spec.maxiter,
            start=start,
            on_iterate=record,
        )
        if rows:
            rows[-1]["finished"] = True
            hist_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    first, best = rows[0], min(rows, key=lambda r: r["objective"])
    x_final = np.asarray(best["x"])
    parts = {}
    for label, x in (("initial", x0), ("final", x_final)):
        _, p = objective(spec, jnp.asarray(x))
        parts[label] = {k: float(p[k]) for k in ("recovery", "sp_penalty", "size")}
    say(
        f"{spec.name}: held-out check, {int(spec.held_out.states.in_workspace.sum())} states x "
        "2 designs by full batch rollouts"
    )
    held = {"initial": evaluate(spec, x0), "final": evaluate(spec, x_final)}
    result = {
        "name": spec.name,
        "version": __version__,
        "variables": list(spec.space.names),
        "params_initial": params_dict(spec, x0),
        "params_final": params_dict(spec, x_final),
        "x_initial": x0.tolist(),
        "x_final": x_final.tolist(),
        "objective_initial": first["objective"],
        "objective_final": best["objective"],
        "objective_parts": parts,
        "iterations": rows[-1]["iteration"],
        "best_iteration": best["iteration"],
        "training_states": int(spec.training.states.in_workspace.sum()),
        "held_out": held,
        "seconds": time.perf_counter() - t_start,
    }
    (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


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
