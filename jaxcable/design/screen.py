r"""The screen: global, then local. Candidate designs spread over the design box are judged by
the verdict itself (full, unsmoothed rollouts of the training states), and the best of them
start the gradient refinement (:func:`jaxcable.design.optimize.minimize_bounded`).

Why: the smooth objective (:mod:`jaxcable.design.tune`) is a surrogate with local minima and
jumps at rollout events; L-BFGS-B from one start finds the minimum of the basin it starts in.
A coarse global look at the quantity that matters (the clean share) picks better basins.

* :func:`candidates`: the initial design and ``count`` points of the additive recurrence
  ``frac(s + k alpha)`` (Roberts' R-sequence, seeded shift; NumPy only:
  :func:`jaxcable.studies.states.quasi_random`) mapped into the box ``[lower, upper]``.
* :func:`run_screen`: each admissible candidate's training verdict
  (:func:`jaxcable.design.tune.verdicts`: designs x states as one batch of failure cases when
  the design sets safe poses only; one design after another otherwise), the table and the
  ranking.
* :func:`rank_key` / :func:`ranking`: the clean share on the training states, ties broken by
  the smaller recovery time p95 (no state reached: the worst), then by the earlier candidate
  (the initial design first). A candidate that cannot be rolled out (an SP outside the
  residual static workspace or the frame) ranks below every admissible one.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from jaxcable.design.tune import TuneSpec, admissible, verdict_metrics, verdicts
from jaxcable.design.variables import DesignSpace
from jaxcable.studies.states import quasi_random

__all__ = ["candidates", "rank_key", "ranking", "run_screen"]


def candidates(space: DesignSpace, count: int, seed: int = 0) -> np.ndarray:
    r"""``(count + 1, n_vars)`` designs: row 0 the initial design, then ``count`` points of
    the seeded R-sequence in the box (``lower + (upper - lower) u``, ``u`` in ``[0, 1)``)."""
    u = quasi_random(int(count), len(space.variables), int(seed))
    return np.vstack([space.initial[None, :], space.lower + space.scale * u])


def rank_key(metrics: dict | None) -> tuple[int, float, float]:
    r"""The sort key of a verdict summary (:func:`~jaxcable.design.tune.verdict_metrics`),
    larger is better: ``(admissible, clean share, -p95)``; ``None``: not admissible."""
    if metrics is None:
        return (0, -np.inf, -np.inf)
    p95 = float(metrics["recovery_time_p95_s"])
    return (1, float(metrics["clean_share"]), -p95 if np.isfinite(p95) else -np.inf)


def ranking(table: list[dict | None]) -> list[int]:
    """The indices of ``table`` (verdict summaries, None: not admissible), best first; a tie
    keeps the earlier index first."""
    return sorted(range(len(table)), key=lambda i: (*(-k for k in rank_key(table[i])), i))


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
            metrics[i] = verdict_metrics(v)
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
