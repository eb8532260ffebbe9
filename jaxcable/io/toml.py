r"""Reading TOML files at the edge: values, tables, overrides, and where an error comes from.

Every file kind (robot, sweep, case, study, ...) is parsed with these helpers into the typed
objects of the library, which validate themselves; this layer only checks what is TOML's
business (tables, keys, types) and translates the objects' errors into messages that name the
file and the key, or the ``--set`` override that set the key.

:class:`Source` carries the file's path, the document that describes its format and the
overrides applied to it; ``source.at("robot", "tau_max")`` is ``"case.toml: [robot]
tau_max"``, or ``"--set robot.tau_max=1"`` when an override set that key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.errors import ConfigError, InputError

__all__ = [
    "Source",
    "read_toml",
    "parse_overrides",
    "apply_overrides",
    "numeric",
    "finite",
    "point",
    "axis_values",
    "table",
    "as_bool",
    "as_int",
    "as_float",
    "as_str",
]

_AXIS_KEYS = ("start", "stop", "num", "step", "values")


def _key_text(keys: tuple[str, ...]) -> str:
    if not keys:
        return ""
    if len(keys) == 1:
        return f"[{keys[0]}]"
    return f"[{keys[0]}] " + ".".join(keys[1:])


@dataclasses.dataclass(frozen=True)
class Source:
    r"""Where the values being parsed come from.

    Attributes:
        path: the file (as given by the user; ``"<sweep>"`` and the like for dicts).
        doc: the document that describes the file's format (named in messages).
        overrides: ``((key parts), "key=value")`` of the ``--set`` overrides applied.
    """

    path: str
    doc: str = ""
    overrides: tuple[tuple[tuple[str, ...], str], ...] = ()

    def at(self, *keys: str) -> str:
        """``"file: [table] key"``, or ``"--set table.key=value"`` when an override set this
        key or a table above it."""
        for okeys, text in reversed(self.overrides):
            # The override set this key or a table above it, or (below table level) a part
            # of this key (``grid.x.num`` for an error about ``[grid] x``).
            if keys[: len(okeys)] == okeys or (len(keys) >= 2 and okeys[: len(keys)] == keys):
                return f"--set {text}"
        where = _key_text(tuple(keys))
        return f"{self.path}: {where}" if where else self.path

    def error(self, keys: tuple[str, ...], problem: str, fix: str | None = None) -> ConfigError:
        """A :class:`ConfigError` about ``keys``: ``"<at>: <problem>; <fix>"`` (about a whole
        table: ``"file: [table] <problem>"``)."""
        sep = " " if len(keys) == 1 and not self.at(*keys).startswith("--set") else ": "
        return ConfigError(f"{self.at(*keys)}{sep}{problem}", fix=fix, field=".".join(keys))

    def see_doc(self) -> str:
        return f" (see {self.doc})" if self.doc else ""

    def wrap(self, err: InputError, table: tuple[str, ...], keymap: dict | None = None):
        r"""Translate an object's :class:`~jaxcable.errors.InputError` into a
        :class:`ConfigError` at the key of its field: ``table + (keymap.get(field, field),)``
        (``keymap`` values may be tuples of keys, absolute from the file's top)."""
        field = err.field
        problem, sep = err.problem, ": "
        if field and problem.startswith(field):
            # "tau_min: expected ..." -> "[robot] tau_min: expected ..."; "params.rho = 0.1:
            # ..." -> "[params] rho = 0.1: ...".
            rest = problem[len(field) :]
            problem, sep = (rest[2:], ": ") if rest.startswith(": ") else (rest, "")
        if field is None:
            keys = table
        else:
            mapped = (keymap or {}).get(field, field)
            keys = tuple(mapped) if isinstance(mapped, tuple) else (*table, mapped)
        if len(keys) == 1 and sep == ": ":
            sep = " "
        return ConfigError(
            f"{self.at(*keys)}{sep}{problem}", fix=err.fix, cli_fix=err.cli_fix, field=field
        )


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read a TOML file; returns ``(data, text)``. Errors name the file."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory; expected a TOML file")
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the file ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file; expected a TOML file") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def parse_overrides(overrides) -> list[tuple[tuple[str, ...], Any, str]]:
    r"""``--set KEY=VALUE`` items (dotted keys, TOML values) as ``(key parts, value, text)``.
    Raises :class:`ConfigError` naming the override."""
    out = []
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        parts = tuple(p.strip() for p in key.split("."))
        if not sep or not key or not all(parts):
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. grid.x.num=2401")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise ConfigError(
                f"--set {item}: the value is not TOML",
                fix='quote strings (key="text"), write lists as [1, 2, 3]',
            ) from None
        out.append((parts, value, f"{key}={text.strip()}"))
    return out


def apply_overrides(data: dict, overrides, path: str = "", doc: str = ""):
    r"""Apply ``--set KEY=VALUE`` overrides to parsed TOML data (a new dict), e.g.
    ``grid.x.num=2401`` or ``variant.method="iterative"``. Returns ``(data, source)`` with the
    :class:`Source` that names the overrides in later errors."""
    data = copy.deepcopy(data)
    parsed = parse_overrides(overrides)
    for parts, value, text in parsed:
        node = data
        for i, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(
                    f"--set {text}: '{'.'.join(parts[: i + 1])}' is a value in "
                    f"{path or 'the file'}, not a table"
                )
        node[parts[-1]] = value
    source = Source(path, doc, tuple((parts, text) for parts, _, text in parsed))
    return data, source


def numeric(value: Any, source: Source, keys: tuple[str, ...], *, ndim=None) -> np.ndarray:
    """A TOML value as a float array (``ndim``: an int or a tuple of allowed ranks)."""
    bad = isinstance(value, bool | str | dict)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        bad = True
    if bad or arr.dtype == object:
        raise source.error(keys, f"expected a number or an array of numbers, got {value!r}")
    ndims = (ndim,) if isinstance(ndim, int) else ndim
    if ndims is not None and arr.ndim not in ndims:
        what = {0: "a number", 1: "a list of numbers", 2: "a list of lists of numbers"}
        expected = " or ".join(what.get(n, f"{n} dimensions") for n in ndims)
        raise source.error(keys, f"expected {expected}, got {value!r}")
    return arr


def finite(value: Any, source: Source, keys: tuple[str, ...], *, ndim=None) -> np.ndarray:
    """:func:`numeric` that also refuses NaN and infinity."""
    arr = numeric(value, source, keys, ndim=ndim)
    if not np.all(np.isfinite(arr)):
        raise source.error(keys, f"expected finite numbers, got {value!r}")
    return arr


def as_float(
    tab: dict, key: str, source: Source, keys: tuple[str, ...], *, positive=False, nonneg=False
) -> float:
    """A finite scalar (``positive``: > 0; ``nonneg``: >= 0)."""
    value = float(finite(tab[key], source, (*keys, key), ndim=0))
    if positive and not value > 0:
        raise source.error((*keys, key), f"expected a positive number, got {value:g}")
    if nonneg and value < 0:
        raise source.error((*keys, key), f"expected a non-negative number, got {value:g}")
    return value


def as_int(tab: dict, key: str, source: Source, keys: tuple[str, ...], lo: int = 1) -> int:
    """An integer >= ``lo``."""
    value = tab[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise source.error((*keys, key), f"expected an integer >= {lo}, got {value!r}")
    return value


def as_bool(tab: dict, key: str, source: Source, keys: tuple[str, ...]) -> bool:
    value = tab[key]
    if not isinstance(value, bool):
        raise source.error((*keys, key), f"expected true or false, got {value!r}")
    return value


def as_str(tab: dict, key: str, source: Source, keys: tuple[str, ...], choices=None) -> str:
    value = tab[key]
    if not isinstance(value, str) or (choices is not None and value not in choices):
        expected = " or ".join(f'"{c}"' for c in choices) if choices else "a string"
        raise source.error((*keys, key), f"expected {expected}, got {value!r}")
    return value


def point(value: Any, source: Source, keys: tuple[str, ...]) -> np.ndarray:
    """A finite point ``[x, y, z]`` [m]."""
    arr = numeric(value, source, keys, ndim=(0, 1, 2))
    if arr.shape != (3,):
        raise source.error(keys, f"expected a point [x, y, z] in m, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise source.error(keys, f"expected finite coordinates, got {value!r}")
    return arr


def check_top(data: dict, allowed: tuple[str, ...], source: Source) -> None:
    """A file's top level: no unknown table or key, and ``name`` / ``description`` strings."""
    extra = sorted(set(data) - set(allowed))
    if extra:
        raise source.error(
            (),
            f"unknown table(s) or key(s) {extra}; expected some of {list(allowed)}"
            f"{source.see_doc()}",
        )
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise source.error((), f"{key}: expected a string, got {data[key]!r}")


def table(
    data: Any,
    name: str,
    allowed: tuple[str, ...],
    source: Source,
    required: tuple[str, ...] = (),
    *,
    keys: tuple[str, ...] | None = None,
) -> dict:
    """Table ``name`` of ``data`` (empty if absent), checked for unknown and missing keys."""
    keys = (name,) if keys is None else keys
    tab = data.get(name, {}) if isinstance(data, dict) else data
    if not isinstance(tab, dict):
        raise source.error(keys, f"[{name}] must be a table, got {tab!r}")
    extra = sorted(set(tab) - set(allowed))
    if extra:
        raise source.error(
            keys,
            f"unknown key(s) {extra}; expected some of {list(allowed)}{source.see_doc()}",
        )
    for key in required:
        if key not in tab:
            raise source.error(keys, f"missing key '{key}'{source.see_doc()}")
    return tab


def axis_values(value: Any, source: Source, keys: tuple[str, ...]) -> np.ndarray:
    """An axis: a number, a list of numbers, or a table {start, stop, num | step} / {values}."""
    if isinstance(value, dict):
        extra = sorted(set(value) - set(_AXIS_KEYS))
        if extra:
            raise source.error(
                keys,
                f"unknown key(s) {extra}; an axis is a number, a list, {{start, stop, num}}, "
                "{start, stop, step} or {values}",
            )
        if "values" in value:
            if len(value) != 1:
                raise source.error(keys, "'values' cannot be combined with other keys")
            return axis_values(value["values"], source, (*keys, "values"))
        for key in ("start", "stop"):
            if key not in value:
                raise source.error(keys, f"missing key '{key}' (and 'num' or 'step')")
        start = float(finite(value["start"], source, (*keys, "start"), ndim=0))
        stop = float(finite(value["stop"], source, (*keys, "stop"), ndim=0))
        if ("num" in value) == ("step" in value):
            raise source.error(keys, "give exactly one of 'num' (count) or 'step' (spacing)")
        if "num" in value:
            num = value["num"]
            if isinstance(num, bool) or not isinstance(num, int):
                raise source.error((*keys, "num"), f"expected an integer count, got {num!r}")
            if num < 1:
                raise source.error((*keys, "num"), f"empty range (num = {num}); use num >= 1")
            if num == 1 and start != stop:
                raise source.error(keys, "num = 1 needs start == stop (or give a number)")
            if num > 1 and start == stop:
                raise source.error(keys, f"start == stop = {start:g} with num = {num}")
            return np.linspace(start, stop, num)
        step = float(finite(value["step"], source, (*keys, "step"), ndim=0))
        if step <= 0:
            raise source.error((*keys, "step"), f"expected a positive spacing, got {step:g}")
        if stop < start:
            raise source.error(keys, f"empty range (stop {stop:g} < start {start:g})")
        # Round the count so that stop is included despite floating-point spacing.
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        return start + step * np.arange(n)
    arr = np.atleast_1d(finite(value, source, keys, ndim=(0, 1)))
    if arr.size == 0:
        raise source.error(keys, "empty list; give at least one value")
    if len(np.unique(arr)) != arr.size:
        raise source.error(keys, f"repeated values {arr.tolist()}; coordinates must differ")
    return arr
