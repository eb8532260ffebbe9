r"""The screen: global, then local. Candidate designs spread over the design box are judged by
the verdict itself (full, unsmoothed rollouts of the training states), and the best of them
start the gradient refinement (:func:`jaxcable.design.optimize.minimize_bounded`).

Why: the smooth objective (:mod:`jaxcable.design.tune`) is a surrogate with local minima and
jumps at rollout events; L-BFGS-B from one start finds the minimum of the basin it starts in.
A coarse global look at the quantity that matters (the clean share) picks better basins.

* :func:`candidates`: the initial design and ``count`` points of the additive recurrence
  ``frac(s + k alpha)`` (Roberts' R-sequence, seeded shift; NumPy only:
  :func:`jaxcable.studies.states.quasi_random`) mapped into the box ``[lower, upper]``; per
  cable (one 3-dimensional sequence per cable's block) for the SPs of several cables.
* :func:`run_screen`: each admissible candidate's training verdict
  (:func:`jaxcable.design.tune.verdicts`: designs x states as one batch of failure cases when
  the design sets safe poses only; one design after another otherwise), the table and the
  ranking.
* :func:`rank_key` / :func:`ranking`: the clean share on the training states (less the
  design's size cost where the objective is the clean-share surrogate with a size weight:
  :func:`~jaxcable.design.tune.scored`, the same units as the objective), ties broken by
  the smaller recovery time p95 (no state reached: the worst), then by the earlier candidate
  (the initial design first). A candidate that cannot be rolled out (an SP outside the
  residual static workspace or the frame) ranks below every admissible one.
* **Per cable** (:func:`cable_variables`, :func:`compose`): a design of the safe poses of
  several broken cables is separable, the states of cable ``b`` depending on ``b``'s SP
  alone. The screen then judges each candidate per cable (on the states of that cable; a
  cable whose SP is not admissible keeps the initial SP for the roll-out and ranks last for
  that cable) and composes designs from the per-cable best: the ``r``-th start takes each
  cable's ``r``-th best SP. A composite's training verdict is assembled from its cables'
  verdicts exactly (no new roll-out). The composites are appended to the table as rows
  ``k + r`` with ``composite = {cable: candidate}``; ``k`` candidates of one roll-out each
  screen every cable.
* **Successive halving** (``[screen] states``, per cable): every candidate is judged on the
  first ``states`` training states only (the quasi-random sequence's prefix; the states cycle
  through the broken cables, so each cable gets its share), the best ``finalists`` of each
  cable again on all of them (as composites: finalist ``r`` takes each cable's ``r``-th best),
  and the starts are composed from those full verdicts. The screen's cost is that of the
  prefix; the choice among the best is made on all the states, against the winner's curse of
  a best-of-64 on a few hundred states.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from jaxcable.design.tune import (
    TuneSpec,
    Verdict,
    admissible,
    scored,
    sp_only,
    verdict_metrics,
    verdicts,
)
from jaxcable.design.variables import DesignSpace
from jaxcable.studies.states import quasi_random

__all__ = [
    "candidates",
    "rank_key",
    "ranking",
    "sp_groups",
    "cable_variables",
    "repair_per_cable",
    "per_cable_metrics",
    "compose",
    "run_screen",
]


def sp_groups(space: DesignSpace) -> dict[int, np.ndarray]:
    """``{cable (0-based): variable indices}`` of a design of safe poses only (one cable
    included), else ``{}``."""
    if not sp_only(space):
        return {}
    out: dict[int, list[int]] = {}
    for i, name in enumerate(space.names):
        out.setdefault(int(name.split(".")[1]) - 1, []).append(i)
    return {b: np.asarray(v) for b, v in sorted(out.items())}


def repair_per_cable(spec: TuneSpec, xs, groups: dict[int, np.ndarray]):
    r"""Each design of ``xs`` with, per cable of ``groups``, its own SP where that SP is
    admissible (:func:`~jaxcable.design.tune.admissible` with the other cables at the
    initial design) and the initial SP elsewhere: ``(designs (k, n_vars), {cable: [reason or
    None per design]})``."""
    x0 = spec.space.initial
    designs = np.repeat(x0[None, :], len(xs), axis=0)
    reasons: dict[int, list] = {}
    for b, idx in groups.items():
        reasons[b] = []
        for i, x in enumerate(xs):
            y = np.array(x0, float)
            y[idx] = np.asarray(x, float)[idx]
            reason = admissible(spec, y)
            reasons[b].append(reason)
            if reason is None:
                designs[i, idx] = y[idx]
    return designs, reasons


def candidates(space: DesignSpace, count: int, seed: int = 0) -> np.ndarray:
    r"""``(count + 1, n_vars)`` designs: row 0 the initial design, then ``count`` points of
    the seeded R-sequence in the box (``lower + (upper - lower) u``, ``u`` in ``[0, 1)``).

    A design of the safe poses of several cables (:func:`sp_groups`) is judged per cable,
    so each cable's block of ``u`` is the R-sequence of its own dimension (3 for x, y, z),
    the same points for every cable: a cable's ``count`` SPs then cover its box as well as
    a screen of that cable alone would. One R-sequence of all the variables covers each
    3-dimensional projection less evenly (measured: the four-cable screen's best SP of
    cable 3 was 4.3 points of held-out clean share below a brute force of the same size,
    BENCHMARKS.md)."""
    groups = sp_groups(space)
    if len(groups) > 1:
        u = np.empty((int(count), len(space.variables)))
        for idx in groups.values():
            u[:, idx] = quasi_random(int(count), len(idx), int(seed))
    else:
        u = quasi_random(int(count), len(space.variables), int(seed))
    return np.vstack([space.initial[None, :], space.lower + space.scale * u])


def rank_key(metrics: dict | None) -> tuple[int, float, float]:
    r"""The sort key of a verdict summary (:func:`~jaxcable.design.tune.verdict_metrics`),
    larger is better: ``(admissible, clean share, -p95)``; ``None``: not admissible. Where the
    summary has a ``score`` (:func:`~jaxcable.design.tune.scored`: the clean share less the
    design's size cost), the score stands for the clean share."""
    if metrics is None:
        return (0, -np.inf, -np.inf)
    p95 = float(metrics["recovery_time_p95_s"])
    share = float(metrics.get("score", metrics["clean_share"]))
    return (1, share, -p95 if np.isfinite(p95) else -np.inf)


def ranking(table: list[dict | None]) -> list[int]:
    """The indices of ``table`` (verdict summaries, None: not admissible), best first; a tie
    keeps the earlier index first."""
    return sorted(range(len(table)), key=lambda i: (*(-k for k in rank_key(table[i])), i))


def cable_variables(spec: TuneSpec) -> dict[int, np.ndarray]:
    r"""``{cable (0-based): indices of its variables}`` for a design of safe poses only with
    more than one cable; ``{}`` otherwise (not separable per cable, or one cable)."""
    groups = sp_groups(spec.space)
    return groups if len(groups) > 1 else {}


def per_cable_metrics(spec: TuneSpec, v: Verdict, study=None) -> dict[int, dict]:
    """:func:`verdict_metrics` of ``v`` on the states of each broken cable of the design."""
    study = spec.training if study is None else study
    broken = np.asarray(study.states.broken)
    sim = np.asarray(v.simulated, bool)
    return {
        b: verdict_metrics(v._replace(simulated=sim & (broken == b))) for b in cable_variables(spec)
    }


def compose(spec: TuneSpec, xs, vs: list[Verdict], picks: dict[int, int], study=None):
    r"""The design taking cable ``b``'s SP coordinates from design ``picks[b]`` of ``xs``,
    and its verdict assembled from theirs (exact: state ``s`` depends on its own cable's SP
    only). Cables not in ``picks`` keep the initial design's coordinates and verdict rows
    must then come from a design that has them: every cable must be in ``picks``."""
    study = spec.training if study is None else study
    broken = np.asarray(study.states.broken)
    x = np.array(spec.space.initial, float)
    arrays = [np.array(a) for a in vs[next(iter(picks.values()))]]
    for b, idx in cable_variables(spec).items():
        k = picks[b]
        x[idx] = np.asarray(xs[k], float)[idx]
        rows = broken == b
        for a, src in zip(arrays, vs[k], strict=True):
            a[rows] = np.asarray(src)[rows]
    return x, Verdict(*arrays)


def _screen_per_cable(spec: TuneSpec, xs: np.ndarray, progress) -> dict:
    """The per-cable screen (module docstring); the same record as :func:`run_screen`."""
    cables = cable_variables(spec)
    x0 = spec.space.initial
    repaired, reasons_b = repair_per_cable(spec, xs, cables)
    run = [i for i in range(len(xs)) if any(reasons_b[b][i] is None for b in cables)]
    full = spec.training
    two = 0 < spec.screen_states < full.states.n  # successive halving: a prefix first
    stage1 = (
        dataclasses.replace(full, states=full.states.take(np.arange(spec.screen_states)))
        if two
        else full
    )
    n = int(np.asarray(stage1.states.in_workspace).sum())
    if progress:
        progress(
            f"{spec.name}: screen per cable, {len(xs)} candidate designs x {n} training states "
            f"by full rollouts (cables {[b + 1 for b in cables]} judged apart)"
            + (f", then the best {spec.finalists} on all {full.states.n}" if two else "")
        )
    chunk = min(spec.chunk_states, max(1, len(run)) * full.states.n)
    vs: list[Verdict | None] = [None] * len(xs)
    rolled = verdicts(spec, repaired[run], study=stage1, chunk_states=chunk)
    for i, v in zip(run, rolled, strict=True):
        vs[i] = v
    by_cable = [None if v is None else per_cable_metrics(spec, v, stage1) for v in vs]
    per_cable = {
        b: [
            by_cable[i][b] if reasons_b[b][i] is None and by_cable[i] is not None else None
            for i in range(len(xs))
        ]
        for b in cables
    }
    orders = {b: ranking(per_cable[b]) for b in cables}
    reasons = [
        next((f"cable {b + 1}: {reasons_b[b][i]}" for b in cables if reasons_b[b][i]), None)
        for i in range(len(xs))
    ]
    metrics = [verdict_metrics(vs[i]) if reasons[i] is None else None for i in range(len(xs))]
    table_x = [np.asarray(x, float) for x in xs]
    composite: list[dict | None] = [None] * len(xs)
    starts = []
    ok_b = {b: [i for i in orders[b] if per_cable[b][i] is not None] for b in cables}
    extra = {}
    if all(ok_b.values()):
        filled = [vv if vv is not None else vs[run[0]] for vv in vs]
        if two:  # the best `finalists` of each cable, as composites, on all training states
            k = spec.finalists
            fin = [{b: ok_b[b][min(r, len(ok_b[b]) - 1)] for b in cables} for r in range(k)]
            fin_x = [compose(spec, repaired, filled, pk, stage1)[0] for pk in fin]
            fin_v = verdicts(spec, np.stack([x0, *fin_x]), chunk_states=chunk)
            init_v, fin_v = fin_v[0], fin_v[1:]
            per2 = [per_cable_metrics(spec, v) for v in fin_v]
            order2 = {b: ranking([m[b] for m in per2]) for b in cables}
            extra = {
                "initial_training": verdict_metrics(init_v),
                "initial_per_cable": {
                    str(b + 1): m for b, m in per_cable_metrics(spec, init_v).items()
                },
                "finalists": {
                    str(b + 1): [
                        {"candidate": int(fin[r][b]), "training": per2[r][b]} for r in order2[b]
                    ]
                    for b in cables
                },
            }
            for r in range(spec.refine):
                rows = {b: order2[b][min(r, k - 1)] for b in cables}
                x, v = compose(spec, fin_x, fin_v, rows)
                table_x.append(x)
                metrics.append(verdict_metrics(v))
                reasons.append(None)
                composite.append({str(b + 1): int(fin[rows[b]][b]) for b in cables})
                starts.append(len(table_x) - 1)
        else:
            for r in range(spec.refine):
                picks = {b: ok_b[b][min(r, len(ok_b[b]) - 1)] for b in cables}
                x, v = compose(spec, repaired, filled, picks)
                table_x.append(x)
                metrics.append(verdict_metrics(v))
                reasons.append(None)
                composite.append({str(b + 1): int(k) for b, k in picks.items()})
                starts.append(len(table_x) - 1)
    order = ranking(metrics)
    starts = starts or [i for i in order if metrics[i] is not None][: spec.refine] or [0]
    return {
        "x": np.stack(table_x),
        "reasons": reasons,
        "metrics": metrics,
        "order": order,
        "starts": starts,
        "chunk_states": chunk,
        "composite": composite,
        "per_cable": {
            str(b + 1): {"metrics": per_cable[b], "order": orders[b], "reasons": reasons_b[b]}
            for b in cables
        },
        "screen_states": stage1.states.n,
        **extra,
    }


def run_screen(spec: TuneSpec, progress: Callable[[str], None] | None = None) -> dict:
    r"""Screen ``spec.screen`` candidates (and the initial design) by their training verdict.

    Returns ``{"x": (k, n_vars), "reasons": [str | None] (why a candidate is not admissible),
    "metrics": [dict | None] (training verdict summaries), "order": [int] (best first),
    "starts": [int] (the best ``spec.refine`` admissible candidates; none admissible:
    ``[0]``), "chunk_states": int (the rollouts' batch shape, for later verdicts to reuse),
    "seconds": float}``.
    """
    t0 = time.perf_counter()
    xs = candidates(spec.space, spec.screen, spec.screen_seed)
    if cable_variables(spec) and admissible(spec, spec.space.initial) is None:
        rec = _screen_per_cable(spec, xs, progress)
        return {**rec, "seconds": time.perf_counter() - t0}
    reasons = [admissible(spec, x) for x in xs]
    ok = [i for i, r in enumerate(reasons) if r is None]
    n = int(np.asarray(spec.training.states.in_workspace).sum())
    if progress:
        progress(
            f"{spec.name}: screen, {len(ok)} of {len(xs)} candidate designs admissible x "
            f"{n} training states by full rollouts"
        )
    chunk = min(spec.chunk_states, max(1, len(ok)) * spec.training.states.n)
    metrics: list[dict | None] = [None] * len(xs)
    if ok:
        for i, v in zip(ok, verdicts(spec, xs[ok], chunk_states=chunk), strict=True):
            metrics[i] = scored(spec, verdict_metrics(v), xs[i])
    order = ranking(metrics)
    # None admissible (initial robot or strategy values that leave an SP unreachable): the
    # initial design starts alone, as without a screen.
    starts = [i for i in order if metrics[i] is not None][: spec.refine] or [0]
    return {
        "x": xs,
        "reasons": reasons,
        "metrics": metrics,
        "order": order,
        "starts": starts,
        "chunk_states": chunk,
        "seconds": time.perf_counter() - t0,
    }
