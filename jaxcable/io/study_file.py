r"""Failure-study files (TOML, ``docs/studies.md``) into :class:`~jaxcable.studies.StudySpec`.

:func:`load_study` reads a file, applies ``--set`` overrides (``safe_pose.position=[x, y, z]``,
``robot.c_min=-1.4``, ``states.count=500``, ...) and returns a :class:`StudyFile`. The objects
validate themselves; this module checks the TOML structure and translates their errors into
messages that name the file and key, or the override, before any work is done.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.chunks import Axis
from jaxcable.errors import InputError
from jaxcable.io.case_file import SETTINGS_KEYMAP, settings_from_tables
from jaxcable.io.robot_file import robot_table
from jaxcable.io.toml import (
    Source,
    apply_overrides,
    as_bool,
    as_float,
    as_int,
    as_str,
    axis_values,
    check_top,
    finite,
    point,
    read_toml,
    table,
)
from jaxcable.limits.workspace import slice_barycentre
from jaxcable.model.robot import check_two_broken
from jaxcable.recovery.types import PLANNING
from jaxcable.recovery.validate import check_robot_supported
from jaxcable.studies.spec import DEFAULT_CHUNK_STATES, DTYPES, PARAM_UNITS, StudySpec
from jaxcable.studies.states import (
    DIRECTIONS,
    SAMPLINGS,
    Interval,
    Levels,
    StateSampling,
    failure_name,
)

__all__ = ["StudyFile", "load_study", "study_from_dict", "STUDY_DOC"]

STUDY_DOC = "docs/studies.md"
_TOP = (
    "name",
    "description",
    "robot",
    "states",
    "safe_pose",
    "planning",
    "params",
    "strategy",
    "control",
    "simulation",
    "run",
)
_STATE_KEYS = (
    "sampling",
    "count",
    "seed",
    "region",
    "broken",
    "time",
    "x",
    "y",
    "z",
    "speed",
    "direction",
    "second_failure_time",
)

#: The direction rules as a file writes them: '"sphere", "horizontal", "towards_sp"'.
_DIRECTION_TEXT = ", ".join(f'"{d}"' for d in DIRECTIONS)


#: At most this many chunks per planning variant (and parameter value) from ``[run]
#: chunk_states``: each chunk writes ~100 files and costs the run layer a little Python, so a
#: file's small chunks (16 states: quick first results) grow with ``states.count`` (10^8
#: states in chunks of 16 would be 10^9 files); ``--chunk-states`` sets them exactly.
MAX_CHUNKS_PER_VARIANT = 100_000


@dataclasses.dataclass(frozen=True)
class StudyFile:
    r"""A parsed study file: the :class:`~jaxcable.studies.StudySpec`, the sampling that made
    its states, and the number of states per chunk (``[run] chunk_states``, raised where the
    study would have more than :data:`MAX_CHUNKS_PER_VARIANT` chunks per variant)."""

    spec: StudySpec
    sampling: StateSampling
    chunk_states: int = DEFAULT_CHUNK_STATES
    #: ``[run] batch_states``: states per rollout batch (None: the default,
    #: :data:`~jaxcable.studies.engine.BATCH_STATES`; :func:`~jaxcable.runs.run_study`).
    batch_states: int | None = None


def _quantity(value: Any, source: Source, keys: tuple[str, ...], *, grid: bool):
    """A number (one level), a list (levels), {min, max[, num]} (a range) or {levels}."""
    if isinstance(value, dict):
        extra = sorted(set(value) - {"min", "max", "num", "levels"})
        if extra:
            raise source.error(keys, f"unknown key(s) {extra}; expected {{min, max}} or {{levels}}")
        if "levels" in value:
            if len(value) != 1:
                raise source.error(keys, "'levels' cannot be combined with min / max")
            return Levels(tuple(axis_values(value["levels"], source, (*keys, "levels"))))
        for key in ("min", "max"):
            if key not in value:
                raise source.error(keys, f"missing key '{key}' (a range is {{min, max}})")
        lo = float(finite(value["min"], source, (*keys, "min"), ndim=0))
        hi = float(finite(value["max"], source, (*keys, "max"), ndim=0))
        if lo > hi:
            raise source.error(keys, f"empty range (min {lo:g} > max {hi:g})")
        num = value.get("num", 0)
        if "num" in value and (isinstance(num, bool) or not isinstance(num, int) or num < 1):
            raise source.error((*keys, "num"), f"expected a positive integer, got {num!r}")
        if grid and num < 1:
            raise source.error(keys, "a grid needs num (the number of levels) for a range")
        return Interval(lo, hi, num)
    return Levels(tuple(axis_values(value, source, keys)))


def _distinct_ints(values, lo: int, hi: int) -> bool:
    if not isinstance(values, list) or not values or len(set(map(repr, values))) != len(values):
        return False
    return all(isinstance(b, int) and not isinstance(b, bool) and lo <= b <= hi for b in values)


def _sampling(data: dict, source: Source, m: int) -> StateSampling:
    tab = table(data, "states", _STATE_KEYS, source, required=("broken",))
    keys = ("states",)
    sampling = as_str(tab, "sampling", source, keys, SAMPLINGS) if "sampling" in tab else "quasi"
    grid = sampling == "grid"
    broken = _broken_sets(tab["broken"], source, m)
    q = {}
    for key, default in (("x", None), ("y", None), ("z", None), ("speed", 0.0), ("time", 0.5)):
        if key not in tab and default is None:
            raise source.error(keys, f"missing key '{key}' (a range {{min, max}} or levels)")
        q[key] = _quantity(tab.get(key, default), source, ("states", key), grid=grid)
    direction = tab.get("direction", "sphere")
    if isinstance(direction, str):
        if direction not in DIRECTIONS:
            raise source.error(
                ("states", "direction"),
                f"expected {_DIRECTION_TEXT} or [[dx, dy, dz], ...], got {direction!r}",
            )
    else:
        direction = finite(direction, source, ("states", "direction"), ndim=2)
        if direction.shape[1] != 3 or np.any(np.linalg.norm(direction, axis=1) == 0):
            raise source.error(("states", "direction"), "expected non-zero vectors [dx, dy, dz]")
    kw = {}
    if "count" in tab:
        kw["count"] = as_int(tab, "count", source, keys)
    if "seed" in tab:
        kw["seed"] = as_int(tab, "seed", source, keys, lo=0)
    if "region" in tab:
        kw["region"] = as_str(tab, "region", source, keys, ("workspace", "box"))
    if "second_failure_time" in tab:
        kw["second_delay"] = _quantity(
            tab["second_failure_time"], source, ("states", "second_failure_time"), grid=grid
        )
    try:
        return StateSampling(
            x=q["x"],
            y=q["y"],
            z=q["z"],
            speed=q["speed"],
            direction=direction,
            time=q["time"],
            broken=tuple(b - 1 if isinstance(b, int) else (b[0] - 1, b[1] - 1) for b in broken),
            sampling=sampling,
            **kw,
        )
    except InputError as err:
        raise source.wrap(err, ("states",)) from None


def _broken_sets(value, source: Source, m: int) -> list:
    r"""``states.broken`` (1-based): a cable, a list of distinct cables, a list of pairs
    ``[[1, 2], ...]`` (two broken: the first listed fails first) mixed with cables, or
    ``"pairs"`` (every pair ``a < b``)."""
    keys = ("states", "broken")
    if value == "pairs":
        return [[a, b] for a in range(1, m + 1) for b in range(a + 1, m + 1)]
    value = [value] if isinstance(value, int) and not isinstance(value, bool) else value
    singles = [b for b in value if not isinstance(b, list)] if isinstance(value, list) else None
    pairs = [b for b in value if isinstance(b, list)] if isinstance(value, list) else []
    pair_ok = all(len(p) == 2 and _distinct_ints(p, 1, m) for p in pairs)
    if singles is None or (singles and not _distinct_ints(singles, 1, m)) or not pair_ok:
        raise source.error(
            keys,
            f"expected distinct cable numbers 1..{m} (1-based, as in the paper), pairs of "
            f'two different cables [[1, 2], ...] or "pairs", got {value!r}',
        )
    if not value or len({repr(b) for b in value}) != len(value):
        raise source.error(keys, f"expected distinct broken sets, got {value!r}")
    if pairs:
        try:
            check_two_broken(m, "broken")
        except InputError as err:
            raise source.wrap(err, ("states",)) from None
    return value


def _safe_poses(data: dict, source: Source, robot, sampling) -> dict:
    needed = sampling.needed_poses()
    tab = table(data, "safe_pose", ("position", "height", "bounded"), source)
    if ("position" in tab) == ("height" in tab):
        raise source.error(
            ("safe_pose",),
            "give exactly one of position (one [x, y, z] for every broken cable, or a table "
            "{1 = [x, y, z], ...} per cable) or height = z (the barycentre of each cable's "
            "residual workspace slice, as the paper)",
        )
    if "height" in tab:
        z = as_float(tab, "height", source, ("safe_pose",))
        bounded = as_bool(tab, "bounded", source, ("safe_pose",)) if "bounded" in tab else False
        out = {}
        for b in needed:
            dead = b if isinstance(b, int) else np.isin(np.arange(robot.n_cables), b)
            try:
                out[b] = slice_barycentre(robot, z, dead, bounded=bounded)
            except InputError as err:
                err = InputError(
                    f"{err.problem} with {'cable' if isinstance(b, int) else 'cables'} "
                    f"{failure_name(b)} broken",
                    fix=err.fix,
                    field=err.field,
                )
                raise source.wrap(err, ("safe_pose",), {"z": "height"}) from None
        return out
    pos = tab["position"]
    keys = ("safe_pose", "position")
    if isinstance(pos, dict):
        given = {}
        by_name = {failure_name(b): b for b in needed}
        for key, value in pos.items():
            if key.isdigit() and 1 <= int(key) <= robot.n_cables and key not in by_name:
                continue  # a cable no state breaks alone
            if key not in by_name:
                raise source.error(
                    keys,
                    f"expected the broken sets {list(by_name)} as keys (a cable, or a pair "
                    f'"1-2"), got {key!r}',
                )
            given[by_name[key]] = point(value, source, (*keys, key))
        missing = [failure_name(b) for b in needed if b not in given]
        if missing:
            raise source.error(keys, f"no safe pose for broken cable(s) {missing}")
        return given
    p = point(pos, source, keys)
    return {b: p for b in needed}


def study_from_dict(
    data: dict[str, Any], where: str | Source = "<study>", *, base_dir=".", text: str = ""
) -> StudyFile:
    r"""Build a :class:`StudyFile` from parsed study TOML; every problem raises
    :class:`~jaxcable.errors.ConfigError` naming the file (or override), the key and the fix."""
    source = where if isinstance(where, Source) else Source(str(where), STUDY_DOC)
    check_top(data, _TOP, source)
    robot, _, _ = robot_table(data, source, base_dir, intact_ok=False, broken=False)
    try:
        check_robot_supported(robot)
    except InputError as err:
        raise source.wrap(err, ("robot",)) from None
    sampling = _sampling(data, source, robot.n_cables)
    sp = _safe_poses(data, source, robot, sampling)
    plan_tab = table(data, "planning", ("variants",), source)
    variants = plan_tab.get("variants", list(PLANNING))
    names_ok = isinstance(variants, list) and all(v in PLANNING for v in variants)
    if not names_ok or not variants or len(set(variants)) != len(variants):
        raise source.error(
            ("planning", "variants"),
            f"expected distinct names among {list(PLANNING)}, got {variants!r}",
        )
    ptab = table(data, "params", tuple(PARAM_UNITS), source)
    params = tuple(
        Axis(k, axis_values(v, source, ("params", k)), PARAM_UNITS[k]) for k, v in ptab.items()
    )
    settings = settings_from_tables(data, source)
    run = table(data, "run", ("chunk_states", "batch_states", "dtype"), source)
    chunk = as_int(run, "chunk_states", source, ("run",)) if "chunk_states" in run else None
    batch = as_int(run, "batch_states", source, ("run",)) if "batch_states" in run else None
    dtype = as_str(run, "dtype", source, ("run",), DTYPES) if "dtype" in run else "float64"
    try:
        states = sampling.lazy(robot, sp)
    except InputError as err:
        raise source.wrap(err, ("states",), {"sp": ("safe_pose",)}) from None
    sp_key = "position" if "position" in data.get("safe_pose", {}) else "height"
    keymap = {
        **SETTINGS_KEYMAP,
        "sp": ("safe_pose", sp_key),
        "broken": ("states", "broken"),
        "planning": ("planning", "variants"),
        "duration": ("simulation", "duration"),
        "dtype": ("run", "dtype"),
        **{f"params.{p.name}": ("params", p.name) for p in params},
    }
    try:
        spec = StudySpec(
            robot=robot,
            states=states,
            settings=settings,
            planning=tuple(variants),
            params=params,
            sp=sp,
            dtype=dtype,
            name=data.get("name", Path(source.path).stem),
            description=data.get("description", ""),
            text=text,
            source=source.path,
        )
    except InputError as err:
        raise source.wrap(err, (), keymap) from None
    chunk = max(chunk or DEFAULT_CHUNK_STATES, -(-spec.states.n // MAX_CHUNKS_PER_VARIANT))
    return StudyFile(spec=spec, sampling=sampling, chunk_states=chunk, batch_states=batch)


def load_study(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> StudyFile:
    r"""Load a failure-study file with ``--set`` overrides; returns a :class:`StudyFile`.
    Raises :class:`~jaxcable.errors.ConfigError` before any work."""
    data, text = read_toml(path)
    data, source = apply_overrides(data, overrides, str(path), STUDY_DOC)
    if overrides:
        text += "\n# --set overrides\n" + "".join(f"# {o}\n" for o in overrides)
    return study_from_dict(data, source, base_dir=Path(path).parent, text=text)
