r"""Sweep files (TOML, ``docs/sweeps.md``) into :class:`~jaxcable.maps.SweepSpec` objects.

:func:`load_sweep` reads a file, applies ``--set`` style overrides and returns a
:class:`SweepFile` (the spec and the chunk size). The spec validates itself; this module checks
the TOML structure and translates the spec's errors into messages that name the file and key
(or the override), before any work is done.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.errors import InputError
from jaxcable.io.robot_file import robot_table
from jaxcable.io.toml import (
    Source,
    apply_overrides,
    axis_values,
    check_top,
    finite,
    point,
    read_toml,
    table,
)
from jaxcable.maps.spec import (
    DEFAULT_CHUNK_ITEMS,
    PARAM_UNITS,
    Axis,
    SweepSpec,
    fibonacci_sphere,
    line_directions,
)

__all__ = ["SweepFile", "load_sweep", "sweep_from_dict", "SWEEP_DOC"]

SWEEP_DOC = "docs/sweeps.md"
_TOP = (
    "name",
    "description",
    "robot",
    "grid",
    "direction",
    "lines",
    "motion",
    "variant",
    "params",
    "derivatives",
    "run",
)


@dataclasses.dataclass(frozen=True)
class SweepFile:
    r"""A parsed sweep file: the :class:`~jaxcable.maps.SweepSpec` and the number of items per
    chunk (``[run] chunk_items``)."""

    spec: SweepSpec
    chunk_items: int = DEFAULT_CHUNK_ITEMS

    def __iter__(self):
        # Deprecated: loaders returned ``(spec, chunk_items)`` tuples before 0.2.
        warnings.warn(
            "unpacking load_sweep(...) as (spec, chunk_items) is deprecated; use .spec and "
            ".chunk_items",
            DeprecationWarning,
            stacklevel=2,
        )
        return iter((self.spec, self.chunk_items))


def _directions(dtab: dict, source: Source) -> tuple[str, Any, Any]:
    given = [k for k in ("towards", "vectors", "sphere") if k in dtab]
    if len(given) != 1:
        raise source.error(
            ("direction",),
            "give exactly one of towards = [x, y, z] (a safe pose), vectors = [[dx, dy, dz], "
            f"...] or sphere = N, got {given or 'none'}",
        )
    rule = given[0]
    if rule == "towards":
        return rule, point(dtab["towards"], source, ("direction", "towards")), None
    if rule == "vectors":
        keys = ("direction", "vectors")
        vectors = finite(dtab["vectors"], source, keys, ndim=2)
        if vectors.shape[1] != 3 or len(vectors) == 0:
            raise source.error(keys, f"expected a list of [dx, dy, dz], got shape {vectors.shape}")
        norms = np.linalg.norm(vectors, axis=1)
        if np.any(norms == 0):
            raise source.error(keys, "a zero vector has no direction")
        return rule, None, vectors / norms[:, None]
    n = dtab["sphere"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise source.error(
            ("direction", "sphere"), f"expected a number of directions >= 1, got {n!r}"
        )
    return "sphere", None, fibonacci_sphere(n)


def sweep_from_dict(
    data: dict[str, Any],
    where: str | Source = "<sweep>",
    *,
    base_dir: str | Path = ".",
    text: str = "",
) -> SweepFile:
    r"""Build a :class:`SweepFile` from parsed sweep TOML (``docs/sweeps.md``). Every problem
    raises :class:`~jaxcable.errors.ConfigError` naming the file (or override), the table and
    key, and the fix, before any work is done."""
    source = where if isinstance(where, Source) else Source(str(where), SWEEP_DOC)
    check_top(data, _TOP, source)
    robot, broken, _ = robot_table(data, source, base_dir, intact_ok=True)
    broken_index = None if broken == 0 else broken - 1

    # Positions and directions: [grid] + [direction], or [lines].
    if ("grid" in data) == ("lines" in data):
        raise source.error((), "give exactly one of [grid] (with [direction]) or [lines]")
    direction_coords: dict = {}
    if "grid" in data:
        grid = table(data, "grid", ("x", "y", "z"), source, required=("x", "y", "z"))
        axes = tuple(Axis(c, axis_values(grid[c], source, ("grid", c)), "m") for c in "xyz")
        if "direction" not in data:
            raise source.error(
                (),
                "missing table [direction] (towards = [x, y, z], vectors = [[...]] or "
                f"sphere = N){source.see_doc()}",
            )
        dtab = table(data, "direction", ("towards", "vectors", "sphere"), source)
        rule, target, directions = _directions(dtab, source)
        target_keys = ("direction", "towards")
    else:
        if "direction" in data:
            raise source.error(("direction",), "belongs with [grid]; [lines] aim at 'center'")
        keys = ("center", "azimuth_deg", "elevation_deg", "distance")
        lines = table(data, "lines", keys, source, required=keys)
        target = point(lines["center"], source, ("lines", "center"))
        az = axis_values(lines["azimuth_deg"], source, ("lines", "azimuth_deg"))
        el = axis_values(lines["elevation_deg"], source, ("lines", "elevation_deg"))
        directions, az_all, el_all = line_directions(az, el)
        direction_coords = {"azimuth_deg": az_all, "elevation_deg": el_all}
        axes = (
            Axis("distance", axis_values(lines["distance"], source, ("lines", "distance")), "m"),
        )
        rule = "line"
        target_keys = ("lines", "center")

    motion = table(data, "motion", ("speed",), source)
    speed = float(finite(motion.get("speed", 0.0), source, ("motion", "speed"), ndim=0))

    variant = table(data, "variant", ("actuator", "method"), source)
    act = variant.get("actuator", [False, True])
    act = [act] if isinstance(act, bool) else act
    if not isinstance(act, list) or not act or not all(isinstance(a, bool) for a in act):
        raise source.error(
            ("variant", "actuator"), f"expected true, false or [false, true], got {act!r}"
        )
    if len(set(act)) != len(act):
        raise source.error(("variant", "actuator"), f"repeated value in {act}")
    method = variant.get("method", "exact")
    if method not in ("exact", "iterative"):
        raise source.error(
            ("variant", "method"), f'expected "exact" or "iterative", got {method!r}'
        )

    ptab = table(data, "params", tuple(PARAM_UNITS), source)
    params = tuple(
        Axis(k, axis_values(v, source, ("params", k)), PARAM_UNITS[k]) for k, v in ptab.items()
    )
    if "speed" in ptab and "speed" in motion:
        raise source.error(("params", "speed"), "speed is both fixed in [motion] and swept here")

    dtab = table(data, "derivatives", ("params",), source)
    derivatives = dtab.get("params", [])
    if not (
        isinstance(derivatives, list)
        and all(isinstance(d, str) and d in PARAM_UNITS for d in derivatives)
        and len(set(derivatives)) == len(derivatives)
    ):
        raise source.error(
            ("derivatives", "params"),
            f"expected distinct names among {list(PARAM_UNITS)}, got {derivatives!r}",
        )

    run = table(data, "run", ("chunk_items",), source)
    chunk_items = run.get("chunk_items", DEFAULT_CHUNK_ITEMS)
    if isinstance(chunk_items, bool) or not isinstance(chunk_items, int) or chunk_items < 1:
        raise source.error(
            ("run", "chunk_items"), f"expected a positive integer, got {chunk_items!r}"
        )

    keymap = {
        "target": target_keys,
        "speed": ("motion", "speed"),
        "method": ("variant", "method"),
        "actuator": ("variant", "actuator"),
        "broken": ("robot", "broken"),
        "directions": ("direction", "vectors"),
        **{f"params.{p.name}": ("params", p.name) for p in params},
    }
    try:
        spec = SweepSpec(
            robot=robot,
            broken=broken_index,
            rule=rule,
            axes=axes,
            target=target,
            directions=directions,
            direction_coords=direction_coords,
            speed=speed,
            params=params,
            actuator=tuple(act),
            method=method,
            derivatives=tuple(derivatives),
            name=data.get("name", Path(source.path).stem),
            description=data.get("description", ""),
            text=text,
            source=source.path,
        )
    except InputError as err:
        raise source.wrap(err, (), keymap) from None
    return SweepFile(spec=spec, chunk_items=chunk_items)


def load_sweep(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> SweepFile:
    r"""Load a sweep file (``docs/sweeps.md``), applying ``--set`` style ``overrides``
    (``["grid.x.num=2401", 'variant.method="iterative"']``).

    Returns a :class:`SweepFile`; raises :class:`~jaxcable.errors.ConfigError` before any
    work."""
    data, text = read_toml(path)
    data, source = apply_overrides(data, overrides, str(path), SWEEP_DOC)
    if overrides:
        text += "\n# --set overrides\n" + "".join(f"# {o}\n" for o in overrides)
    return sweep_from_dict(data, source, base_dir=Path(path).parent, text=text)
