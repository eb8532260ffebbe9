r"""Design variables: a flat vector ``x`` of bounded floats and what each one sets.

A variable is named by where it goes:

* ``sp.<cable>.<x|y|z>``: a coordinate of the safe pose of a broken cable (1-based, as in
  files);
* ``robot.<field>``: a robot float (``mass``, ``rho``, ``jm``, ``b``, ``c_min``, ``c_max``,
  ``tau_min``, ``tau_max``, the motor no-load speed ``omega_0`` and power limit ``p_max``),
  one value for every cable;
* ``settings.<field>``: a float of the strategy (``kp_line``, ``kd_line``,
  ``connect_threshold``, ...).

:meth:`DesignSpace.apply` maps ``x`` (traced or concrete) into the robot, the settings and the
safe poses, so that ``jax.grad`` / ``jax.jacfwd`` of an objective of those reach ``x``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxcable.errors import InputError
from jaxcable.model.robot import CableRobot
from jaxcable.recovery.types import Settings

__all__ = ["Variable", "DesignSpace", "ROBOT_FLOATS", "SETTINGS_FLOATS"]

#: Robot floats a design variable can set (one value for every cable where per cable).
ROBOT_FLOATS = (
    "mass",
    "rho",
    "jm",
    "b",
    "c_min",
    "c_max",
    "tau_min",
    "tau_max",
    "omega_0",
    "p_max",
)
#: Strategy floats a design variable can set.
SETTINGS_FLOATS = (
    "connect_threshold",
    "detection_delay",
    "max_connect_s",
    "kp",
    "kd",
    "kp_line",
    "kd_line",
    "limits_resolution",
    "stab_omega",
)
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclasses.dataclass(frozen=True)
class Variable:
    """One design variable: its name (see the module docstring), bounds and initial value."""

    name: str
    lower: float
    upper: float
    initial: float

    def __post_init__(self):
        parts = self.name.split(".")
        ok = (
            (len(parts) == 3 and parts[0] == "sp" and parts[1].isdigit() and parts[2] in _AXES)
            or (len(parts) == 2 and parts[0] == "robot" and parts[1] in ROBOT_FLOATS)
            or (len(parts) == 2 and parts[0] == "settings" and parts[1] in SETTINGS_FLOATS)
        )
        if not ok:
            raise InputError(
                f"{self.name}: expected sp.<cable>.<x|y|z>, robot.<{'|'.join(ROBOT_FLOATS)}> "
                f"or settings.<{'|'.join(SETTINGS_FLOATS)}>",
                field=self.name,
            )
        lo, hi, x0 = (float(v) for v in (self.lower, self.upper, self.initial))
        if not (np.isfinite([lo, hi, x0]).all() and lo < hi):
            raise InputError(
                f"{self.name}: expected finite bounds min < max, got [{lo}, {hi}]",
                field=self.name,
            )
        if not lo <= x0 <= hi:
            raise InputError(
                f"{self.name}: the initial value {x0} is outside [{lo}, {hi}]",
                fix="widen the bounds or move the initial value",
                field=self.name,
            )


@dataclasses.dataclass(frozen=True)
class DesignSpace:
    """The design variables, in order (the entries of ``x``)."""

    variables: tuple[Variable, ...]

    def __post_init__(self):
        names = [v.name for v in self.variables]
        if not names:
            raise InputError("design: expected at least one variable", field="design")
        if len(set(names)) != len(names):
            raise InputError(f"design: variables named twice in {names}", field="design")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables)

    @property
    def lower(self) -> np.ndarray:
        return np.array([v.lower for v in self.variables])

    @property
    def upper(self) -> np.ndarray:
        return np.array([v.upper for v in self.variables])

    @property
    def initial(self) -> np.ndarray:
        return np.array([v.initial for v in self.variables])

    @property
    def scale(self) -> np.ndarray:
        """The bounds' widths (the optimiser works on ``x / scale``)."""
        return self.upper - self.lower

    def apply(self, x, robot: CableRobot, settings: Settings, sp: dict):
        r"""``(robot, settings, sp)`` with the variables set to ``x``; ``sp`` maps 0-based
        broken cables to ``(3,)`` safe poses."""
        sp = {b: jnp.asarray(p) for b, p in sp.items()}
        robot_changes, settings_changes = {}, {}
        for i, v in enumerate(self.variables):
            kind, *rest = v.name.split(".")
            if kind == "sp":
                b = int(rest[0]) - 1
                if b not in sp:
                    raise InputError(
                        f"{v.name}: cable {b + 1} has no safe pose in this design",
                        field=v.name,
                    )
                sp[b] = sp[b].at[_AXES[rest[1]]].set(x[i])
            elif kind == "robot":
                robot_changes[rest[0]] = jnp.full(
                    jnp.shape(getattr(robot, rest[0])), x[i], dtype=robot.anchors.dtype
                )
            else:
                settings_changes[rest[0]] = x[i]
        if robot_changes:
            robot = robot.replace(**robot_changes)
        if settings_changes:
            settings = dataclasses.replace(settings, **settings_changes)
        return robot, settings, sp

    def describe(self, x) -> dict:
        r"""``x`` as a readable dict: ``{"sp": {"3": [x, y, z]}, "robot": {...},
        "settings": {...}}`` (SP coordinates not in the design keep ``sp_base``'s value)."""
        out: dict = {}
        for v, value in zip(self.variables, np.asarray(x, float).tolist(), strict=True):
            kind, *rest = v.name.split(".")
            if kind == "sp":
                out.setdefault("sp", {}).setdefault(rest[0], {})[rest[1]] = value
            else:
                out.setdefault(kind, {})[rest[0]] = value
        return out
