r"""Tuning a design by gradients: the safe poses, actuator and strategy floats
(:class:`~jaxcable.design.variables.DesignSpace`) against the smooth recovery cost of a batch
of training failure states, a safe-pose constraint and a size cost; verified on held-out
failure states by full, unsmoothed batch rollouts (a failure study, not the objective).

The objective of a design ``x`` (:func:`objective`):

.. math::
    J(x) = \mathrm{mean}_s J_s + w_{tail} \mathrm{CVaR}_{\alpha}(J_s)
         + w_{sp} \sum_b (\delta - \mathrm{margin}_b)_+^2 + \mathrm{size}(x)

with ``J_s`` the smooth cost of training state ``s`` (:mod:`jaxcable.design.objectives`),
``margin_b`` the static tension margin [N] at the SP of broken cable ``b`` and ``delta`` the
margin asked for. Its gradient is forward mode (``jax.jacfwd``: a design has few variables,
the rollout many steps), through the batch rollout.

**The verdict** of a design on a set of states is unsmoothed: full batch rollouts
(:func:`verdicts`, the study engine :func:`jaxcable.studies.engine.compute`), one
:class:`Verdict` (clean, reached, recovery time per state) per design; its summary
(:func:`verdict_metrics`) is the clean share, the reached share and the recovery time's
p50 / p95. Designs that only move safe poses are judged together, designs x states as one
batch of failure cases (a case carries its own SP); a design that sets robot or strategy floats
is rolled out on its own (the rollout shares one robot and one settings across its batch), one
design after another, with one compiled shape for all of them.

**Held out means disjoint.** :class:`TuneSpec` refuses held-out states that repeat a training
state (the same position, velocity, failure time and broken cable); the file layer
(:mod:`jaxcable.io.design_file`) also refuses a held-out seed equal to the training seed, which
gives the training states again as the start of the held-out sequence.

**The paired verdict** (:func:`paired_verdict`): the initial and the final design on the same
held-out states, the states whose verdict flips, and the paired difference of the clean
shares.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable import stats
from jaxcable.design.objectives import (
    DEFAULT_WEIGHTS,
    CostWeights,
    aggregate,
    size_cost,
    soft_clean,
    sp_tension_margin,
    state_costs,
)
from jaxcable.design.variables import DesignSpace
from jaxcable.errors import InputError
from jaxcable.recovery.rollout import rollout
from jaxcable.recovery.types import FailureCase
from jaxcable.studies.engine import compute
from jaxcable.studies.spec import StudySpec
from jaxcable.xla import jit_rollout

__all__ = [
    "KINDS",
    "TuneSpec",
    "Verdict",
    "objective",
    "value_and_grad",
    "sp_only",
    "admissible",
    "evaluate",
    "evaluate_states",
    "held_out_metrics",
    "verdicts",
    "verdict_metrics",
    "size_of",
    "scores_size",
    "scored",
    "paired_verdict",
    "shared_states",
]


#: The recovery terms of a tuning objective (:class:`TuneSpec` ``kind``).
KINDS = ("cost", "clean")


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    r"""A tuning problem.

    Attributes:
        training: the training failure states, robot, settings and SPs (a study; its first
            planning variant is the one tuned).
        held_out: the held-out failure states (a study with another seed).
        space: the design variables.
        weights: the smooth recovery cost's weights.
        kind: the recovery term of the objective: ``"cost"`` (the smooth recovery cost,
            ``weights``) or ``"clean"`` (minus the clean-share surrogate,
            :func:`~jaxcable.design.objectives.soft_clean`, at ``temperature``).
        temperature: the surrogate's temperature, a share of the limits' ranges.
        sp_margin_N: the static tension margin [N] asked for at each SP; sp_weight: per N^2
            of margin missing.
        size_torque, size_rho: the size cost per N m of torque range and per m of drum radius.
        maxiter: L-BFGS-B iterations (per start).
        maxfun: L-BFGS-B evaluations of the objective and its gradient per start, line
            searches included (0: SciPy's default cap, 15000).
        screen: candidate designs of the screen (0: no screen, one start from the initial
            design); refine: the best screened designs refined by L-BFGS-B; screen_seed: the
            seed of the candidates' quasi-random sequence (:mod:`jaxcable.design.screen`);
            screen_states: per cable, the candidates are judged on the first
            ``screen_states`` training states and the best ``finalists`` of each cable again on
            all of them (successive halving; 0: every candidate on all states).
        chunk_states: failure cases per batch of the verdict rollouts (a fixed shape: one
            compilation).
        name, description, text, source: labels and the file's text and path.
    """

    training: StudySpec
    held_out: StudySpec
    space: DesignSpace
    weights: CostWeights = DEFAULT_WEIGHTS
    kind: str = "cost"
    temperature: float = 0.01
    sp_margin_N: float = 2.0
    sp_weight: float = 1.0
    size_torque: float = 0.0
    size_rho: float = 0.0
    maxiter: int = 20
    maxfun: int = 0
    screen: int = 0
    refine: int = 3
    screen_seed: int = 0
    screen_states: int = 0
    finalists: int = 4
    chunk_states: int = 512
    name: str = "tune"
    description: str = ""
    text: str = ""
    source: str = ""

    def __post_init__(self):
        for study, field in ((self.training, "training"), (self.held_out, "held_out")):
            if study.states.two_failures:
                raise InputError(
                    f"{field}: tuning takes studies of one broken cable per state (the safe "
                    "poses are tuned per cable); this study breaks pairs",
                    fix="tune on a single-failure study (states.broken = [1, 2, ...])",
                    field=field,
                )
        for name in ("sp_margin_N", "sp_weight", "size_torque", "size_rho"):
            x = getattr(self, name)
            if not (isinstance(x, int | float) and np.isfinite(x) and x >= 0):
                raise InputError(f"{name}: expected a non-negative number, got {x!r}", field=name)
        if self.kind not in KINDS:
            raise InputError(
                f"kind: expected one of {', '.join(map(repr, KINDS))}, got {self.kind!r}",
                field="kind",
            )
        if not (isinstance(self.temperature, int | float) and self.temperature > 0):
            raise InputError(
                f"temperature: expected a positive number, got {self.temperature!r}",
                field="temperature",
            )
        for name, lo in (
            ("maxiter", 1),
            ("maxfun", 0),
            ("screen", 0),
            ("refine", 1),
            ("screen_seed", 0),
            ("screen_states", 0),
            ("finalists", 1),
            ("chunk_states", 1),
        ):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, int) or x < lo:
                raise InputError(f"{name}: expected an integer >= {lo}, got {x!r}", field=name)
        shared = shared_states(self.training.states, self.held_out.states)
        if shared.size:
            raise InputError(
                f"held_out: {shared.size} of the {self.held_out.states.n} held-out states are "
                f"training states (held-out state {int(shared[0])} first); the verdict would "
                "not be held out",
                fix="draw the held-out states with another seed",
                field="held_out",
            )
        if not np.any(self.training.states.in_workspace):
            raise InputError(
                "training: no training state lies in the nominal workspace", field="states"
            )

    @property
    def planning(self) -> str:
        return self.training.planning[0]


def _cases(states, sp: dict) -> tuple[FailureCase, np.ndarray]:
    """The simulated states as cases, their SPs taken (traced) from ``sp``."""
    run = np.flatnonzero(states.in_workspace)
    sub = states.take(run)
    cases = sub.cases()
    keys = sorted(sp)
    table = jnp.stack([jnp.asarray(sp[b], cases.sp.dtype) for b in keys])
    row = np.searchsorted(np.asarray(keys), np.asarray(sub.broken))
    return dataclasses.replace(cases, sp=table[row]), run


def _terms(kind: str, temperature: float, weights: CostWeights, summary) -> jax.Array:
    """Each training state's term ``(B,)``: its surrogate clean indicator or its cost."""
    if kind == "clean":
        return soft_clean(summary, temperature)
    return state_costs(summary, weights)


def _per_state_terms(spec: TuneSpec, summary) -> jax.Array:
    return _terms(spec.kind, spec.temperature, spec.weights, summary)


def _aggregate_terms(spec: TuneSpec, q: jax.Array) -> jax.Array:
    """The recovery term from the per-state terms: minus the mean surrogate (``clean``) or
    the mean plus the weighted CVaR of the costs (``cost``)."""
    if spec.kind == "clean":
        return -jnp.mean(q)
    return aggregate(q, spec.weights)


def _sp_penalty(spec: TuneSpec, robot, sp: dict) -> jax.Array:
    margins = jnp.stack([sp_tension_margin(robot, p, b) for b, p in sorted(sp.items())])
    return spec.sp_weight * jnp.sum(jnp.maximum(spec.sp_margin_N - margins, 0.0) ** 2)


def objective(spec: TuneSpec, x):
    r"""``(J, parts)`` of the design ``x`` on the training states; ``parts``: the recovery
    term (the smooth cost, or minus the clean-share surrogate: ``spec.kind``), the SP
    penalty, the size cost and the rollout's summary."""
    settings0 = spec.training.settings_at(spec.planning, {})
    robot, settings, sp = spec.space.apply(x, spec.training.robot, settings0, spec.training.sp)
    cases, _ = _cases(spec.training.states, sp)
    _, summary = rollout(robot, cases, settings)
    recovery = _aggregate_terms(spec, _per_state_terms(spec, summary))
    penalty = _sp_penalty(spec, robot, sp)
    size = size_cost(robot, spec.size_torque, spec.size_rho)
    parts = {"recovery": recovery, "sp_penalty": penalty, "size": size, "summary": summary}
    return recovery + penalty + size, parts


@functools.cache
def _terms_jacobian(kind: str, temperature: float, weights: CostWeights):
    r"""The jitted ``(robot, settings, cases) -> (dq/dshift (B, 3), q (B,))``: the per-state
    terms of the objective and their Jacobian w.r.t. one shift of every case's SP (forward
    mode, 3 tangents). It depends on the batch's shapes and the objective's kind only, not on
    the design: every safe-pose tuning of a batch size shares one compiled program."""

    def per_state(robot, settings, cases, shift):
        cases = dataclasses.replace(cases, sp=cases.sp + shift[None, :])
        _, summary = rollout(robot, cases, settings)
        q = _terms(kind, temperature, weights, summary)
        return q, q

    # Kept traced in the command line's runs (jaxcable.xla; ~24 s of tracing per process at
    # the shipped tuning's size): the name holds what the closure captures.
    @functools.partial(jit_rollout, keep=("design.terms_jacobian", kind, temperature, weights))
    def core(robot, settings, cases):
        shift = jnp.zeros(3, cases.sp.dtype)
        return jax.jacfwd(per_state, argnums=3, has_aux=True)(robot, settings, cases, shift)

    return core


def sp_only(space: DesignSpace) -> bool:
    """Whether every design variable is a safe-pose coordinate (a separable design: the
    states of broken cable ``b`` depend on the coordinates of ``b``'s SP alone)."""
    return all(v.name.startswith("sp.") for v in space.variables)


def value_and_grad(spec: TuneSpec, separable: bool | None = None):
    r"""A jitted ``x -> (J, dJ/dx)`` (forward mode).

    A design of safe poses only (:func:`sp_only`) is separable: state ``s`` depends on the SP
    of its own broken cable alone, so the recovery term's gradient needs three tangents
    whatever the number of cables: the Jacobian ``dq_s / dsp_s (B, 3)`` of the per-state
    terms ``q`` (surrogate or cost) by ``jax.jacfwd`` w.r.t. one shift added to every state's
    SP, weighted by ``dR/dq_s`` (the aggregation ``R``: the mean, the CVaR) and summed per
    cable onto its variables. Exact (tested against the plain ``jax.jacfwd``); 12 variables
    of four cables cost what 3 of one cable do. Otherwise (or ``separable=False``)
    ``jax.jacfwd`` of the objective."""
    if separable is None:
        separable = sp_only(spec.space)
    if separable and not sp_only(spec.space):
        raise InputError(
            "separable: the design sets robot or strategy floats, not safe poses only",
            field="separable",
        )
    if not separable:

        def f(x):
            value, _ = objective(spec, x)
            return value, value

        jac = jax.jacfwd(f, has_aux=True)

        @jit_rollout
        def vg(x):
            grad, value = jac(x)
            return value, grad

        return vg

    states = spec.training.states
    broken = np.asarray(states.broken)[np.flatnonzero(states.in_workspace)]
    names = [v.name.split(".") for v in spec.space.variables]
    select = np.zeros((len(names), broken.size, 3))  # variable k <- (state, axis)
    for k, (_, cable, axis) in enumerate(names):
        select[k, broken == int(cable) - 1, "xyz".index(axis)] = 1.0

    core = _terms_jacobian(spec.kind, spec.temperature, spec.weights)
    settings0 = spec.training.settings_at(spec.planning, {})

    def rest(x):  # the SP penalty and the size cost: cheap, reverse mode
        robot, _, sp = spec.space.apply(
            x, spec.training.robot, spec.training.settings, spec.training.sp
        )
        return _sp_penalty(spec, robot, sp) + size_cost(robot, spec.size_torque, spec.size_rho)

    rest_vg = jax.jit(jax.value_and_grad(rest))

    def vg(x):
        x = jnp.asarray(x)
        robot, settings, sp = spec.space.apply(x, spec.training.robot, settings0, spec.training.sp)
        cases, _ = _cases(states, sp)
        jq, q = core(robot, settings, cases)  # (B, 3), (B,): the compiled rollout Jacobian
        value, dq = jax.value_and_grad(lambda q_: _aggregate_terms(spec, q_))(q)
        grad = jnp.einsum("kbj,bj->k", jnp.asarray(select, x.dtype), dq[:, None] * jq)
        v_rest, g_rest = rest_vg(x)
        return value + v_rest, grad + g_rest

    return vg


def design_study(spec: TuneSpec, x, study: StudySpec) -> StudySpec:
    """``study`` (its states, robot, settings) with the design ``x`` applied (concrete)."""
    robot, settings, sp = spec.space.apply(
        jnp.asarray(x, float), study.robot, study.settings, study.sp
    )
    sp = {b: np.asarray(p, float) for b, p in sp.items()}
    states = study.states.take(np.arange(study.states.n))  # a table (sampled states: made)
    per_state = np.stack([sp[int(b)] for b in np.asarray(states.broken)])
    states = dataclasses.replace(states, sp=per_state)
    robot = jax.tree_util.tree_map(np.asarray, robot)
    settings = jax.tree_util.tree_map(lambda v: float(np.asarray(v)), settings)
    return dataclasses.replace(
        study, robot=robot, settings=settings, sp=sp, states=states, planning=(spec.planning,)
    )


def admissible(spec: TuneSpec, x) -> str | None:
    r"""``None`` if the design ``x`` can be rolled out as a study (every SP inside the frame
    and in the residual static workspace of the design's robot, the robot and settings
    valid), else the reason (the :class:`~jaxcable.errors.InputError`'s text)."""
    try:
        design_study(spec, x, spec.training)
    except InputError as err:
        return str(err)
    return None


class Verdict(NamedTuple):
    r"""One design's unsmoothed outcome on ``n`` failure states (full rollouts), per state:
    ``simulated`` (in the nominal workspace: rolled out), ``clean``, ``reached_sp``,
    ``recovery_time_s`` [s] (NaN where the SP was not reached) and ``torque_saturated`` (a
    torque limit was hit), all ``(n,)``; False / NaN where not simulated."""

    simulated: np.ndarray
    clean: np.ndarray
    reached_sp: np.ndarray
    recovery_time_s: np.ndarray
    torque_saturated: np.ndarray


def _verdict_of(d) -> Verdict:
    """The :class:`Verdict` of a study dataset of one planning variant (``state`` last)."""
    sim = np.asarray(d.simulated, bool)
    return Verdict(
        simulated=sim,
        clean=np.asarray(d.clean, bool) & sim,
        reached_sp=np.asarray(d.reached_sp, bool) & sim,
        recovery_time_s=np.where(sim, np.asarray(d.recovery_time_s, float), np.nan),
        torque_saturated=(np.asarray(d.torque_saturated_steps) > 0) & sim,
    )


def verdict_metrics(v: Verdict) -> dict:
    r"""A verdict's summary over the simulated states: the share of clean recoveries and of
    states that reached the SP, the recovery time's p50 / p95 over the states that reached it
    [s] (NaN if none did), and the share that hit a torque limit."""
    sim = np.asarray(v.simulated, bool)
    t = np.asarray(v.recovery_time_s, float)[sim]
    t = t[np.isfinite(t)]
    p50, p95 = np.percentile(t, [50, 95]).tolist() if t.size else [float("nan")] * 2
    return {
        "states": int(sim.sum()),
        "clean_share": float(np.asarray(v.clean)[sim].mean()),
        "reached_share": float(np.asarray(v.reached_sp)[sim].mean()),
        "recovery_time_p50_s": p50,
        "recovery_time_p95_s": p95,
        "torque_saturated_share": float(np.asarray(v.torque_saturated)[sim].mean()),
    }


def size_of(spec: TuneSpec, x) -> float:
    """The size cost of the design ``x`` (:func:`~jaxcable.design.objectives.size_cost` of
    its robot at ``spec.size_torque``, ``spec.size_rho``)."""
    settings = spec.training.settings_at(spec.planning, {})
    robot = spec.space.apply(jnp.asarray(x), spec.training.robot, settings, spec.training.sp)[0]
    return float(size_cost(robot, spec.size_torque, spec.size_rho))


def scores_size(spec: TuneSpec) -> bool:
    r"""Whether the verdict of a design is its clean share less its size cost: the objective
    is the clean-share surrogate (``kind = "clean"``: the size cost is in its units, a share
    per N m or per m) with a size weight, and the design sets robot floats."""
    return (
        spec.kind == "clean"
        and (spec.size_torque > 0 or spec.size_rho > 0)
        and any(v.name.startswith("robot.") for v in spec.space.variables)
    )


def scored(spec: TuneSpec, metrics: dict | None, x) -> dict | None:
    r"""``metrics`` (:func:`verdict_metrics`) with ``size_cost`` and ``score = clean_share -
    size_cost`` where :func:`scores_size` (the ranking then uses the score), else as given."""
    if metrics is None or not scores_size(spec):
        return metrics
    size = size_of(spec, x)
    return {**metrics, "size_cost": size, "score": metrics["clean_share"] - size}


def held_out_metrics(ds) -> dict:
    r"""The held-out verdict of a study dataset (one planning variant):
    :func:`verdict_metrics` of the unsmoothed rollouts' own metrics."""
    return verdict_metrics(_verdict_of(ds.isel(planning=0)))


def _padded(states, chunk: int):
    """``states`` with the last one repeated up to a multiple of ``chunk`` (every batch of the
    rollout then has the shape ``chunk``: one compilation), and the original count."""
    n = states.n
    size = -(-n // chunk) * chunk
    return states.take(np.minimum(np.arange(size), n - 1)), n


def _rolled(study: StudySpec, chunk: int) -> Verdict:
    states, n = _padded(study.states, chunk)
    ds = compute(dataclasses.replace(study, states=states), chunk)
    v = _verdict_of(ds.isel(planning=0))
    return Verdict(*(np.asarray(a)[:n] for a in v))


def verdicts(
    spec: TuneSpec, xs, study: StudySpec | None = None, chunk_states: int | None = None
) -> list[Verdict]:
    r"""The :class:`Verdict` of each design ``xs (k, n_vars)`` on ``study`` (default: the
    training states) by full, unsmoothed batch rollouts, in batches of exactly
    ``chunk_states`` cases (default ``spec.chunk_states``; the last batch padded).

    Designs that set safe poses only: all ``k x n`` cases (the states repeated per design,
    each with its design's SP) in one study, rolled out in batches across designs. Designs
    with robot or strategy floats: one design at a time (the rollout shares one robot and one
    settings across its batch; batching over them would take a ``vmap`` over the robot through
    the event-driven rollout), each in batches of ``min(chunk_states, n)``.

    Every design must be :func:`admissible` (else the study refuses it: InputError).
    """
    study = spec.training if study is None else study
    xs = np.atleast_2d(np.asarray(xs, float))
    chunk = spec.chunk_states if chunk_states is None else int(chunk_states)
    if not all(v.name.startswith("sp.") for v in spec.space.variables):
        chunk = min(chunk, study.states.n)
        return [_rolled(design_study(spec, x, study), chunk) for x in xs]
    studies = [design_study(spec, x, study) for x in xs]  # checks each design's SPs
    n = study.states.n
    idx = np.tile(np.arange(n), len(xs))
    states = dataclasses.replace(
        study.states.take(idx), sp=np.concatenate([np.asarray(s.states.sp) for s in studies])
    )
    v = _rolled(dataclasses.replace(studies[0], states=states), chunk)
    return [Verdict(*(np.asarray(a)[i * n : (i + 1) * n] for a in v)) for i in range(len(xs))]


def evaluate_states(
    spec: TuneSpec, x, study: StudySpec | None = None, chunk_states: int = 512
) -> Verdict:
    r"""The per-state :class:`Verdict` of the design ``x`` on ``study`` (default: the
    held-out states), by full batch rollouts of ``min(chunk_states, n)`` states."""
    study = design_study(spec, x, spec.held_out if study is None else study)
    ds = compute(study, min(chunk_states, study.states.n))
    return _verdict_of(ds.isel(planning=0))


def evaluate(spec: TuneSpec, x, study: StudySpec | None = None, chunk_states: int = 512) -> dict:
    r""":func:`verdict_metrics` of :func:`evaluate_states` (the held-out verdict of ``x``)."""
    return verdict_metrics(evaluate_states(spec, x, study, chunk_states))


def paired_verdict(initial: Verdict, final: Verdict) -> dict:
    r"""The initial and the final design on the same states: the clean share of each, the
    states that flip and the paired difference of the clean shares.

    Over the ``n`` states that both simulated, with ``b`` states clean only with the final
    design (not -> clean) and ``c`` clean only with the initial one (clean -> not), the
    difference is ``final - initial = (b - c) / n``, with 95 % intervals
    (:mod:`jaxcable.stats`: Wilson's score interval of each share, Newcombe's paired hybrid
    score interval of the difference). State indices are positions in the states' order.
    """
    sim = np.asarray(initial.simulated, bool) & np.asarray(final.simulated, bool)
    c0 = np.asarray(initial.clean, bool) & sim
    c1 = np.asarray(final.clean, bool) & sim
    n = int(sim.sum())
    lost = np.flatnonzero(c0 & ~c1)
    gained = np.flatnonzero(~c0 & c1)
    out: dict = {"states": n}
    for label, v, c in (("initial", initial, c0), ("final", final, c1)):
        m = verdict_metrics(Verdict(sim, c, *(np.asarray(a) for a in v[2:])))
        row = {
            "clean": int(c.sum()),
            "clean_share": m["clean_share"],
            "recovery_time_p50_s": m["recovery_time_p50_s"],
            "recovery_time_p95_s": m["recovery_time_p95_s"],
        }
        row["clean_share_ci95"] = list(stats.wilson_interval(int(c.sum()), n))
        out[label] = row
    out["clean_to_not"] = {"count": int(lost.size), "states": lost.tolist()}
    out["not_to_clean"] = {"count": int(gained.size), "states": gained.tolist()}
    out["both_clean"] = int((c0 & c1).sum())
    out["neither_clean"] = int((sim & ~c0 & ~c1).sum())
    out["difference"] = (gained.size - lost.size) / n if n else float("nan")
    pd = stats.paired_difference(c1, c0, mask=sim)
    out["difference_ci95"] = [float(pd.lo), float(pd.hi)]
    out["method"] = (
        "Wilson score intervals (Wilson 1927) of each share; Newcombe's hybrid score "
        "interval for paired shares (Newcombe 1998b, method 10) of the difference"
    )
    return out


def shared_states(a, b) -> np.ndarray:
    r"""The indices of the states of ``b`` (:class:`~jaxcable.studies.states.FailureStates`)
    that are also states of ``a``: the same position, velocity, failure time and broken cable,
    exactly (states drawn from one sequence repeat bit for bit). Only simulated states
    (``in_workspace``) count."""

    def rows(st):
        r = np.concatenate(
            [
                np.asarray(st.r_fail, float),
                np.asarray(st.v_fail, float),
                np.asarray(st.t_fail, float)[:, None],
                np.asarray(st.broken, float)[:, None],
            ],
            axis=1,
        )
        return np.ascontiguousarray(r + 0.0)  # + 0.0: -0.0 and 0.0 alike

    ra, rb = rows(a), rows(b)
    seen = {row.tobytes() for row in ra[np.asarray(a.in_workspace, bool)]}
    ok = np.asarray(b.in_workspace, bool)
    return np.array(
        [i for i, row in enumerate(rb) if ok[i] and row.tobytes() in seen], dtype=np.int64
    )
