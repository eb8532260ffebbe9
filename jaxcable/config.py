r"""Parsing of robot files (TOML) into typed objects, at the edge of the library.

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

Every error is a :class:`ConfigError` naming the file, the key and what is expected.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from jaxcable.robot import CableRobot, make_robot

__all__ = ["ConfigError", "load_robot", "robot_from_dict", "ROBOT_KEYS", "ACTUATOR_KEYS"]

ROBOT_KEYS = ("anchors", "mass", "gravity", "tau_min", "tau_max")
ACTUATOR_KEYS = ("rho", "jm", "b", "c_min", "c_max")
_TOP_KEYS = ("name", "description", "robot", "actuator")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the file, key and fix."""


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read a TOML file; returns ``(data, text)``. Errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the file ({err.strerror})") from err
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def numeric(value: Any, where: str, *, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """A TOML value as a float array; ``where`` names it in errors (``file: key``)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{where}: expected a number or an array of numbers, got {value!r}"
        ) from None
    if isinstance(value, bool) or arr.dtype == object:
        raise ConfigError(f"{where}: expected a number or an array of numbers, got {value!r}")
    ndims = (ndim,) if isinstance(ndim, int) else ndim
    if ndims is not None and arr.ndim not in ndims:
        raise ConfigError(f"{where}: expected {ndims} dimension(s), got shape {arr.shape}")
    return arr


def _table(data: dict, key: str, where: str) -> dict:
    if key not in data:
        raise ConfigError(f"{where}: missing table [{key}]")
    if not isinstance(data[key], dict):
        raise ConfigError(f"{where}: [{key}] must be a table, got {type(data[key]).__name__}")
    return data[key]


def robot_from_dict(data: dict[str, Any], where: str = "<robot>") -> CableRobot:
    r"""Build a robot from the parsed TOML tables (see the module docstring for the keys)."""
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected {_TOP_KEYS}")
    values: dict[str, np.ndarray] = {}
    for table, keys in (("robot", ROBOT_KEYS), ("actuator", ACTUATOR_KEYS)):
        tab = _table(data, table, where)
        extra = set(tab) - set(keys)
        if extra:
            raise ConfigError(
                f"{where}: [{table}] unknown key(s) {sorted(extra)}; expected {list(keys)}"
            )
        for key in keys:
            if key not in tab:
                raise ConfigError(f"{where}: [{table}] missing key '{key}'")
            values[key] = numeric(tab[key], f"{where}: [{table}] {key}")
    try:
        return make_robot(**values)
    except ValueError as err:
        name = str(err).split(":", 1)[0]
        table = "robot" if name in ROBOT_KEYS else "actuator"
        raise ConfigError(f"{where}: [{table}] {err}") from None


def load_robot(path: str | Path) -> CableRobot:
    r"""Load a robot file (TOML, see the module docstring). Raises :class:`ConfigError`."""
    data, _ = read_toml(path)
    return robot_from_dict(data, str(path))
