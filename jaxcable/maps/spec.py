r"""What an acceleration-limit sweep evaluates: :class:`SweepSpec` and its axes.

A :class:`SweepSpec` names a robot, a broken cable, positions (a grid of x, y, z, or lines
through a centre), a direction rule, a speed, extra parameter dimensions and the variant; it
checks itself when it is built (``__post_init__``), so a spec that exists is one the engine
(:mod:`jaxcable.maps.engine`) can evaluate. Sweep files (TOML) are translated into specs by
:func:`jaxcable.io.load_sweep`.

Dimensions, in this order (``docs/sweeps.md``):

* one per swept parameter (``spec.params``: a robot field set for every cable, or ``speed``);
* ``actuator``: with (True) or without (False) the torque rows;
* the geometry: ``(x, y, z)`` for a grid towards a target, ``(x, y, z, direction)`` for a grid
  times fixed or sphere directions, ``(direction, distance)`` for lines through a centre.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.chunks import Axis, array_hasher
from jaxcable.errors import InputError
from jaxcable.limits.api import METHODS
from jaxcable.model.robot import CableRobot, check_in_frame

__all__ = [
    "Axis",
    "SweepSpec",
    "fibonacci_sphere",
    "line_directions",
    "PARAM_UNITS",
    "RULES",
    "derivative_name",
    "DEFAULT_CHUNK_ITEMS",
]

#: Parameters that may be swept as a dimension (robot fields are set for every cable).
PARAM_UNITS = {
    "mass": "kg",
    "tau_min": "N",
    "tau_max": "N",
    "rho": "m",
    "jm": "kg m^2",
    "b": "N m s",
    "c_min": "N m",
    "c_max": "N m",
    "speed": "m/s",
}
RULES = ("towards", "vectors", "sphere", "line")


def derivative_name(limit: str, param: str) -> str:
    """The store variable of ``d limit / d param``: ``d_a_min_d_rho``."""
    return f"d_{limit}_d_{param}"


#: Items (limit pairs) per chunk: about 50 MB of kernel temporaries in float64, and large
#: enough that the per-chunk overhead (dispatch, a Zarr write) is under 2% of the work.
DEFAULT_CHUNK_ITEMS = 1 << 20


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    r"""What a sweep evaluates (units SI; see the module docstring for the layout).

    Attributes:
        robot: the base robot (concrete leaves).
        broken: 0-based index of the broken cable, or None for the intact robot.
        rule: ``"towards"`` (grid towards ``target``), ``"vectors"`` / ``"sphere"`` (grid times
            ``directions``), or ``"line"`` (lines through ``target`` along ``directions``).
        axes: the position axes: ``(x, y, z)`` for grids, ``(distance,)`` for lines.
        target: ``(3,)`` the safe pose (towards) or the lines' centre; None otherwise.
        directions: ``(n, 3)`` unit vectors for vectors / sphere / line rules.
        direction_coords: extra labels over the ``direction`` dimension (name -> ``(n,)``).
        speed: speed along the direction [m/s] when it is not swept.
        params: extra dimensions (names from :data:`PARAM_UNITS`), outermost first.
        actuator: the variants evaluated (the ``actuator`` dimension).
        method: ``"exact"`` or ``"iterative"`` (:func:`jaxcable.accel_limits`).
        derivatives: parameters (names from :data:`PARAM_UNITS`) whose derivatives
            ``d a_min / d p`` and ``d a_max / d p`` are computed too (forward mode; robot
            fields for every cable at once), stored as :func:`derivative_name` variables.
        name, description, text, source: labels and the sweep file's text and path.
    """

    robot: CableRobot
    broken: int | None
    rule: str
    axes: tuple[Axis, ...]
    target: np.ndarray | None = None
    directions: np.ndarray | None = None
    direction_coords: dict = dataclasses.field(default_factory=dict)
    speed: float = 0.0
    params: tuple[Axis, ...] = ()
    actuator: tuple[bool, ...] = (False, True)
    method: str = "exact"
    derivatives: tuple[str, ...] = ()
    name: str = "sweep"
    description: str = ""
    text: str = ""
    source: str = ""

    def __post_init__(self):
        def bad(field, problem, fix=None):
            return InputError(f"{field}: {problem}", fix=fix, field=field)

        if not isinstance(self.robot, CableRobot):
            raise bad("robot", f"expected a CableRobot, got {type(self.robot).__name__}")
        m = self.robot.n_cables
        if self.broken is not None:
            if isinstance(self.broken, bool) or not isinstance(self.broken, int | np.integer):
                raise bad("broken", f"expected a 0-based cable index or None, got {self.broken!r}")
            if not 0 <= self.broken < m:
                raise bad("broken", f"expected a 0-based index in [0, {m - 1}], got {self.broken}")
            if m - 1 < 3:
                raise bad("broken", f"{m} cables minus one leave {m - 1}; the limits need 3")
        if self.rule not in RULES:
            raise bad("rule", f"expected one of {RULES}, got {self.rule!r}")
        derivs = list(self.derivatives)
        unknown = [d for d in derivs if d not in PARAM_UNITS]
        if unknown or len(set(derivs)) != len(derivs):
            raise bad(
                "derivatives",
                f"expected distinct names among {list(PARAM_UNITS)}, got {derivs}",
            )
        if self.method not in METHODS or self.method == "zonotope":
            raise bad("method", f"expected 'exact' or 'iterative', got {self.method!r}")
        names = [a.name for a in self.axes]
        want = ["distance"] if self.rule == "line" else ["x", "y", "z"]
        if names != want:
            raise bad("axes", f"rule {self.rule!r} needs axes {want}, got {names}")
        if self.rule in ("towards", "line"):
            if self.target is None or np.shape(self.target) != (3,):
                raise bad("target", f"rule {self.rule!r} needs a (3,) target point")
            what = "the safe pose" if self.rule == "towards" else "the lines' centre"
            check_in_frame(self.robot, self.target, "target", what)
        if self.rule != "towards":
            dirs = np.asarray(self.directions, dtype=float)
            if dirs.ndim != 2 or dirs.shape[1] != 3 or len(dirs) == 0:
                raise bad("directions", f"expected (n, 3) vectors, got {dirs.shape}")
            norms = np.linalg.norm(dirs, axis=1)
            if not np.all(np.isfinite(dirs)) or np.any(norms == 0):
                raise bad("directions", "expected finite, non-zero vectors")
        if not np.isfinite(self.speed):
            raise bad("speed", f"expected a finite speed [m/s], got {self.speed}")
        for p in self.params:
            if p.name not in PARAM_UNITS:
                raise bad("params", f"cannot sweep {p.name!r}; known {list(PARAM_UNITS)}")
        if len({p.name for p in self.params}) != len(self.params):
            raise bad("params", "a parameter is swept twice")
        for p in self.params:  # every value must give a valid robot (checked now, not mid-sweep)
            if p.name == "speed":
                continue
            for value in p.values:
                try:
                    self.robot.replace(**{p.name: value})
                except InputError as err:
                    raise InputError(
                        f"params.{p.name} = {value:g}: {err.problem}",
                        fix=err.fix,
                        field=f"params.{p.name}",
                    ) from None
        if not self.actuator or len(set(self.actuator)) != len(self.actuator):
            raise bad("actuator", f"expected distinct booleans, got {self.actuator}")
        if self.method == "iterative" and False in self.actuator:
            raise bad(
                "actuator",
                "the iterative method always includes actuator dynamics",
                fix="use actuator = [true] or method = 'exact'",
            )

    @property
    def dtype(self) -> np.dtype:
        """The float dtype of the results: the robot's under JAX's current configuration
        (float64 with ``jax_enable_x64``, else float32)."""
        return np.dtype(jnp.asarray(self.robot.anchors).dtype)

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params) + ("actuator",) + self.geometry_dims

    @property
    def geometry_dims(self) -> tuple[str, ...]:
        if self.rule == "towards":
            return ("x", "y", "z")
        if self.rule == "line":
            return ("direction", "distance")
        return ("x", "y", "z", "direction")

    @property
    def shape(self) -> tuple[int, ...]:
        return (
            tuple(len(p.values) for p in self.params)
            + (len(self.actuator),)
            + tuple(len(a) for a in self.geometry_arrays())
        )

    def geometry_arrays(self) -> list[np.ndarray]:
        """One array per geometry dimension, indexed along its first axis (directions are
        ``(n, 3)``)."""
        axes = {a.name: a.values for a in self.axes}
        dirs = None if self.directions is None else np.asarray(self.directions, dtype=float)
        return [dirs if name == "direction" else axes[name] for name in self.geometry_dims]

    def fingerprint(self) -> str:
        """SHA-256 of everything that determines the results (not the labels or the text)."""
        h, add = array_hasher()

        for leaf in jax.tree_util.tree_leaves(self.robot):
            add(leaf)
        h.update(
            json.dumps(
                [
                    self.broken,
                    self.rule,
                    self.method,
                    list(self.actuator),
                    self.dims,
                    list(self.shape),
                    self.speed,
                    list(self.derivatives),
                ]
            ).encode()
        )
        for a in self.axes + self.params:
            h.update(a.name.encode())
            add(a.values)
        for x in (self.target, self.directions):
            if x is not None:
                add(x)
        return h.hexdigest()


def fibonacci_sphere(n: int) -> np.ndarray:
    r"""``(n, 3)`` unit vectors spread evenly over the sphere (golden-angle spiral)."""
    if n < 1:
        raise InputError(f"n: expected at least 1 direction, got {n}", field="n")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    s = np.sqrt(1.0 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def line_directions(azimuth_deg, elevation_deg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Unit vectors ``e = (cos el cos az, cos el sin az, sin el)`` for every pair of an
    azimuth (in the xy-plane, from +x towards +y) and an elevation (from the xy-plane
    upwards), azimuth outermost. Returns ``(e (n, 3), az (n,), el (n,))`` in degrees."""
    az, el = np.meshgrid(
        np.asarray(azimuth_deg, float), np.asarray(elevation_deg, float), indexing="ij"
    )
    az, el = az.ravel(), el.ravel()
    a, e = np.radians(az), np.radians(el)
    vec = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
    return vec, az, el
