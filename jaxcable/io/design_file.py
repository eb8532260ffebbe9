r"""Tuning and sensitivity files (TOML, ``docs/design.md``) into
:class:`~jaxcable.design.TuneSpec` and :class:`SensitivityFile`.

Both are failure-study files (``[robot]``, ``[states]``, ``[safe_pose]``, ``[strategy]``,
``[simulation]``: :mod:`jaxcable.io.study_file`) with tables of their own:

* tuning: ``[design]`` (the variables: ``"sp.3.x" = {min, max[, initial]}``,
  ``"robot.rho" = {...}``, ``"settings.kp_line" = {...}``), ``[held_out]`` (``count``,
  ``seed``: the held-out states, the training states' sampling with another seed),
  ``[objective]`` (``kind``: ``"cost"`` or ``"clean"``, the cost's weights or the
  surrogate's ``temperature``, the SP margin, the size cost), ``[optimizer]``
  (``maxiter``, ``maxfun``), ``[screen]`` (``count`` candidate designs, the best ``refine`` of them
  refined, ``seed`` of their sequence; ``count = 0``: no screen) and ``[run]``
  (``chunk_states``: the verdict rollouts' batch);
* sensitivity: ``[sensitivity]`` (``params``: ``"all"`` or a list such as
  ``["robot.rho", "settings.kp_line"]``; ``h``: the finite differences' relative step).

Errors name the file (or the override), the key and the fix, before any work is done. Held-out
states must be disjoint from the training states: a held-out seed equal to the training seed
(the same sequence: the held-out states would begin with the training states) and a grid
(the same states whatever the seed) are refused here, any other repeated state by
:class:`~jaxcable.design.TuneSpec`.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.design.objectives import DEFAULT_WEIGHTS, CostWeights
from jaxcable.design.sensitivity import ROBOT_PARAMS, SETTINGS_PARAMS
from jaxcable.design.tune import KINDS, TuneSpec
from jaxcable.design.variables import DesignSpace, Variable
from jaxcable.errors import ConfigError, InputError
from jaxcable.io.study_file import study_from_dict
from jaxcable.io.toml import Source, apply_overrides, as_float, as_int, read_toml, table
from jaxcable.studies.spec import StudySpec

__all__ = ["DESIGN_DOC", "SensitivityFile", "load_tune", "load_sensitivity"]

DESIGN_DOC = "docs/design.md"
_OBJECTIVE = (
    "kind",
    "temperature",
    *(f.name for f in dataclasses.fields(CostWeights)),
    "sp_margin_N",
    "sp_weight",
    "size_torque",
    "size_rho",
)


@dataclasses.dataclass(frozen=True)
class SensitivityFile:
    """A parsed sensitivity file: the failure states (a study) and the parameters."""

    study: StudySpec
    params: tuple[str, ...] | None  # None: every non-zero float
    h: float = 1e-5
    weights: CostWeights = DEFAULT_WEIGHTS

    def __post_init__(self):
        if self.study.states.two_failures:  # its limit metrics are those of one broken cable
            raise InputError(
                "states.broken: the sensitivity study takes one broken cable per state; this "
                "study breaks pairs",
                fix="use single cables (states.broken = [1, 2, ...])",
                field="broken",
            )


def _split(data: dict, own: tuple[str, ...]) -> tuple[dict, dict]:
    rest = {k: v for k, v in data.items() if k not in own}
    return rest, {k: data[k] for k in own if k in data}


def _study(data: dict, source: Source, base_dir, text: str) -> StudySpec:
    data = copy.deepcopy(data)
    data.setdefault("planning", {"variants": ["actuator"]})
    return study_from_dict(data, source, base_dir=base_dir, text=text).spec


#: TuneSpec fields -> their keys in a tuning file (for its errors).
_KEYS = {
    "held_out": ("held_out",),
    "maxiter": ("optimizer", "maxiter"),
    "maxfun": ("optimizer", "maxfun"),
    "screen": ("screen", "count"),
    "refine": ("screen", "refine"),
    "screen_seed": ("screen", "seed"),
    "screen_states": ("screen", "states"),
    "finalists": ("screen", "finalists"),
    "chunk_states": ("run", "chunk_states"),
    "temperature": ("objective", "temperature"),
}


def _check_held_out_seed(states: dict, held: dict, source: Source) -> None:
    """Refuse held-out states drawn as the training states are (before any is drawn)."""
    if states.get("sampling", "quasi") == "grid":
        raise source.error(
            ("states", "sampling"),
            "is 'grid': the held-out states would be the training states (a grid does not "
            "depend on the seed)",
            "sample the training states with sampling = 'quasi' or 'random'",
        )
    train = states.get("seed", 0)
    if "seed" in held and held["seed"] == train:
        raise source.error(
            ("held_out", "seed"),
            f"is {train!r}, the seed of the training states ([states] seed): the held-out "
            "states would begin with the training states",
            f"choose another seed (e.g. {train + 1})" if isinstance(train, int) else None,
        )


def _initial(name: str, study: StudySpec, source: Source, keys) -> float:
    kind, *rest = name.split(".")
    if kind == "sp":
        b = int(rest[0]) - 1
        if b not in study.sp:
            raise source.error(
                keys,
                f"cable {b + 1} is not a broken cable of [states] broken",
                "add it there or remove this variable",
            )
        return float(study.sp[b]["xyz".index(rest[1])])
    value = np.asarray(getattr(study.robot if kind == "robot" else study.settings, rest[0]))
    if value.size > 1 and not np.all(value == value.reshape(-1)[0]):
        raise source.error(
            keys,
            f"{rest[0]} differs between cables {value.tolist()}; a design variable sets "
            "one value for every cable",
            "give it an 'initial' value",
        )
    return float(value.reshape(-1)[0])


def _space(tab: dict, study: StudySpec, source: Source) -> DesignSpace:
    if not tab:
        raise source.error(("design",), f"missing or empty table{source.see_doc()}")
    out = []
    for name, spec in tab.items():
        keys = ("design", name)
        spec = table(
            {name: spec}, name, ("min", "max", "initial"), source, ("min", "max"), keys=keys
        )
        lo = as_float(spec, "min", source, keys)
        hi = as_float(spec, "max", source, keys)
        try:
            Variable(name, lo, hi, lo)  # checks the name and the bounds first
            x0 = (
                as_float(spec, "initial", source, keys)
                if "initial" in spec
                else _initial(name, study, source, keys)
            )
            out.append(Variable(name, lo, hi, x0))
        except ConfigError:
            raise
        except InputError as err:
            raise source.error(keys, str(err).split(": ", 1)[-1]) from None
    return DesignSpace(tuple(out))


def _design_table(own: dict, source: Source) -> dict:
    r"""``[design]`` with nested tables flattened to dotted names: ``"sp.3.x" = {...}``,
    ``[design.sp.3] x = {...}`` and ``--set design.sp.3.x={...}`` are the same variable."""
    tab = own.get("design", {})
    if not isinstance(tab, dict):
        raise source.error(("design",), f"[design] must be a table, got {tab!r}")
    flat: dict = {}

    def walk(prefix: tuple[str, ...], value) -> None:
        if isinstance(value, dict) and value and not ({"min", "max", "initial"} & set(value)):
            for k, v in value.items():
                walk((*prefix, str(k)), v)
        else:
            flat[".".join(prefix)] = value

    for key, value in tab.items():
        walk((str(key),), value)
    return flat


def load_tune(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> TuneSpec:
    r"""Load a tuning file with ``--set`` overrides; returns a
    :class:`~jaxcable.design.TuneSpec`. Raises :class:`~jaxcable.errors.ConfigError`."""
    data, text = read_toml(path)
    data, source = apply_overrides(data, overrides, str(path), DESIGN_DOC)
    text += "".join(f"# --set {o}\n" for o in overrides)
    rest, own = _split(data, ("design", "held_out", "objective", "optimizer", "screen"))
    base = Path(path).parent
    training = _study(rest, source, base, text)
    held = table(own, "held_out", ("count", "seed"), source)
    held_data = copy.deepcopy(rest)
    states = held_data.setdefault("states", {})
    if isinstance(states, dict):
        seed = as_int(held, "seed", source, ("held_out",), lo=0) if "seed" in held else None
        _check_held_out_seed(states, held, source)
        states["seed"] = seed if seed is not None else int(states.get("seed", 0)) + 1
        if "count" in held:
            states["count"] = as_int(held, "count", source, ("held_out",))
    held_out = _study(held_data, source, base, text)
    scr = table(own, "screen", ("count", "refine", "seed", "states", "finalists"), source)
    screen = {
        field: as_int(scr, key, source, ("screen",), lo=lo)
        for field, key, lo in (
            ("screen", "count", 0),
            ("refine", "refine", 1),
            ("screen_seed", "seed", 0),
            ("screen_states", "states", 0),
            ("finalists", "finalists", 1),
        )
        if key in scr
    }
    run = rest.get("run")
    if isinstance(run, dict) and "chunk_states" in run:  # checked by the study's parser
        screen["chunk_states"] = run["chunk_states"]
    obj = dict(table(own, "objective", _OBJECTIVE, source))
    kind = obj.pop("kind", "cost")
    if kind not in KINDS:
        raise source.error(
            ("objective", "kind"),
            f"is {kind!r}",
            f"use one of {', '.join(map(repr, KINDS))} (docs/design.md, 'Objectives')",
        )
    values = {k: as_float(obj, k, source, ("objective",), nonneg=True) for k in obj}
    weights = {
        k: v for k, v in values.items() if k in {f.name for f in dataclasses.fields(CostWeights)}
    }
    others = {k: v for k, v in values.items() if k not in weights}
    opt = table(own, "optimizer", ("maxiter", "maxfun"), source)
    maxiter = as_int(opt, "maxiter", source, ("optimizer",)) if "maxiter" in opt else 20
    maxfun = as_int(opt, "maxfun", source, ("optimizer",), lo=0) if "maxfun" in opt else 0
    space = _space(_design_table(own, source), training, source)
    try:
        return TuneSpec(
            training=training,
            held_out=held_out,
            space=space,
            weights=CostWeights(**weights),
            kind=kind,
            maxiter=maxiter,
            maxfun=maxfun,
            name=data.get("name", Path(path).stem),
            description=data.get("description", ""),
            text=text,
            source=str(path),
            **screen,
            **others,
        )
    except InputError as err:
        raise source.wrap(err, ("objective",), _KEYS) from None


def load_sensitivity(path: str | Path, overrides: list[str] | tuple[str, ...] = ()):
    r"""Load a sensitivity file with ``--set`` overrides; returns a :class:`SensitivityFile`."""
    data, text = read_toml(path)
    data, source = apply_overrides(data, overrides, str(path), DESIGN_DOC)
    text += "".join(f"# --set {o}\n" for o in overrides)
    rest, own = _split(data, ("sensitivity", "objective"))
    study = _study(rest, source, Path(path).parent, text)
    tab = table(own, "sensitivity", ("params", "h"), source)
    params: Any = tab.get("params", "all")
    known = [f"robot.{p}" for p in ROBOT_PARAMS] + [f"settings.{p}" for p in SETTINGS_PARAMS]
    if params == "all":
        params = None
    elif not (isinstance(params, list) and params and all(p in known for p in params)):
        raise source.error(
            ("sensitivity", "params"),
            f'expected "all" or a list of names among {known}, got {params!r}',
        )
    else:
        params = tuple(params)
    h = as_float(tab, "h", source, ("sensitivity",), positive=True) if "h" in tab else 1e-5
    obj = table(own, "objective", tuple(f.name for f in dataclasses.fields(CostWeights)), source)
    weights = CostWeights(**{k: as_float(obj, k, source, ("objective",), nonneg=True) for k in obj})
    return SensitivityFile(study=study, params=params, h=h, weights=weights)
