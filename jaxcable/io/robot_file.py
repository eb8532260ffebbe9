r"""Robot files (TOML) into :class:`~jaxcable.model.CableRobot` objects.

A robot file has two tables (units SI; ``sweeps/robots/paper.toml`` is the paper's robot)::

    name = "paper"            # optional
    description = "..."       # optional

    [robot]
    anchors = [[0, 0, 1], [2.4, 0, 1], [2.4, 1.6, 1], [0, 1.6, 1]]   # (m, 3) [m]
    mass = 3.0                # [kg]
    gravity = [0, 0, -9.81]   # [m/s^2]
    tau_min = 5.0             # [N], scalar or one per cable
    tau_max = 50.0

    [actuator]                # scalars or one value per cable
    rho = 0.04                # drum radius [m]
    jm = 5e-4                 # motor inertia [kg m^2]
    b = 1.6e-3                # viscous friction [N m s]
    c_min = -2.0              # torque bounds [N m]; pulling is negative
    c_max = 2.0
    # optional, default inf (off): motor no-load speed [rad/s] and power limit [W]
    # (docs/conventions.md, "Motor speed and power limits")
    omega_0 = inf
    p_max = inf

Sweep, case and study files name a robot in their own ``[robot]`` table (:func:`robot_table`):
a robot file (default: the paper's robot) with per-field overrides and the broken cable.
Every error is a :class:`~jaxcable.errors.ConfigError` naming the file, the key and the fix.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from jaxcable.errors import InputError
from jaxcable.io.toml import Source, finite, numeric, read_toml, table
from jaxcable.model.robot import CableRobot, make_robot, paper_robot

__all__ = [
    "load_robot",
    "robot_from_dict",
    "robot_table",
    "ROBOT_KEYS",
    "ACTUATOR_KEYS",
    "SPEED_KEYS",
]

ROBOT_KEYS = ("anchors", "mass", "gravity", "tau_min", "tau_max")
ACTUATOR_KEYS = ("rho", "jm", "b", "c_min", "c_max")
#: Optional ``[actuator]`` keys, ``inf`` (off) by default: the motor speed and power limits.
SPEED_KEYS = ("omega_0", "p_max")
ROBOT_DOC = "docs/sweeps.md"
_TOP_KEYS = ("name", "description", "robot", "actuator")


def _table_of(field: str) -> str:
    return "robot" if field in ROBOT_KEYS else "actuator"


def robot_from_dict(data: dict[str, Any], where: str | Source = "<robot>") -> CableRobot:
    r"""Build a robot from the parsed TOML tables (see the module docstring for the keys)."""
    source = where if isinstance(where, Source) else Source(str(where), ROBOT_DOC)
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise source.error((), f"unknown key(s) {unknown}; expected {list(_TOP_KEYS)}")
    values: dict[str, Any] = {}
    for name, keys, extra in (
        ("robot", ROBOT_KEYS, ()),
        ("actuator", ACTUATOR_KEYS, SPEED_KEYS),
    ):
        if name not in data:
            raise source.error((), f"missing table [{name}]{source.see_doc()}")
        tab = table(data, name, keys + extra, source, required=keys)
        for key in keys:
            values[key] = finite(tab[key], source, (name, key))
        for key in extra:  # may be inf (off); make_robot checks they are positive
            if key in tab:
                values[key] = numeric(tab[key], source, (name, key))
    try:
        return make_robot(**values)
    except InputError as err:
        field = err.field or "anchors"
        raise source.wrap(err, (_table_of(field),)) from None


def load_robot(path: str | Path) -> CableRobot:
    r"""Load a robot file (TOML, see the module docstring). Raises
    :class:`~jaxcable.errors.ConfigError`."""
    data, _ = read_toml(path)
    return robot_from_dict(data, Source(str(path), ROBOT_DOC))


def robot_table(
    data: dict, source: Source, base_dir: str | Path, *, intact_ok: bool, broken: bool = True
) -> tuple[CableRobot, int, dict]:
    r"""The ``[robot]`` table of a sweep, case or study file: a robot ``file`` (relative to
    ``base_dir``; default the paper's robot) with per-field overrides, and the broken cable's
    1-based number ``broken`` (0 = intact, if ``intact_ok``; not in the table if ``broken`` is
    False: a study's broken cables are in its ``[states]``).

    Returns ``(robot, broken, table)``."""
    allowed = (
        "file",
        *(("broken",) if broken else ()),
        *ROBOT_KEYS,
        *ACTUATOR_KEYS,
        *SPEED_KEYS,
    )
    rob = table(data, "robot", allowed, source)
    if "file" in rob:
        if not isinstance(rob["file"], str):
            raise source.error(("robot", "file"), f"expected a path string, got {rob['file']!r}")
        path = Path(rob["file"])
        robot = load_robot(path if path.is_absolute() else Path(base_dir) / path)
    else:
        robot = paper_robot()
    changes = {
        k: (numeric if k in SPEED_KEYS else finite)(v, source, ("robot", k))
        for k, v in rob.items()
        if k in ROBOT_KEYS + ACTUATOR_KEYS + SPEED_KEYS
    }
    if changes:
        try:
            robot = robot.replace(**changes)
        except InputError as err:
            raise source.wrap(err, ("robot",)) from None
    m = robot.n_cables
    if not broken:
        return robot, 0, rob
    if "broken" not in rob:
        raise source.error(
            ("robot",),
            f"missing key 'broken' (the failing cable, 1..{m}"
            + (", or 0 for the intact robot)" if intact_ok else ")"),
        )
    broken = rob["broken"]
    lo = 0 if intact_ok else 1
    if isinstance(broken, bool) or not isinstance(broken, int) or not lo <= broken <= m:
        expected = (
            f"0 (intact) or a cable number 1..{m}" if intact_ok else f"the failing cable, 1..{m}"
        )
        raise source.error(
            ("robot", "broken"), f"expected {expected} (1-based, as in the paper), got {broken!r}"
        )
    if broken and m - 1 < 3:
        raise source.error(
            ("robot", "broken"),
            f"this robot has {m} cables: with cable {broken} broken {m - 1} are left, and the "
            "limits need at least 3",
            fix="use broken = 0 (intact) or a robot with more cables",
        )
    return robot, broken, rob
