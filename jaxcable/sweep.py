r"""Acceleration-limit sweeps: the paper's Figs. 5-7 and parameter studies, as labelled arrays.

A :class:`SweepSpec` says what to evaluate (a robot, a broken cable, positions, a direction
rule, a speed, extra parameter dimensions, the variant); :func:`plan` lays its items out on a
grid of labelled dimensions and cuts it into chunks; :func:`iter_chunks` evaluates the chunks
with one jitted kernel per variant (the single-sample :func:`jaxcable.limits_kernel`, vmapped,
sharded over all local devices). :mod:`jaxcable.store` writes them to a resumable Zarr store;
:func:`compute` keeps them in memory. Sweep files (TOML) are parsed by
:func:`jaxcable.config.load_sweep`.

Dimensions, in this order (``docs/sweeps.md``):

* one per swept parameter (``spec.params``: a robot field set for every cable, or ``speed``);
* ``actuator``: with (True) or without (False) the torque rows;
* the geometry: ``(x, y, z)`` for a grid towards a target, ``(x, y, z, direction)`` for a grid
  times fixed or sphere directions, ``(direction, distance)`` for lines through a centre.

Directions: towards the target ``d = target - r`` (zero within :data:`AT_TARGET` of the target
itself, which is then infeasible, NaN); fixed or sphere unit vectors; on a line
``r = c + s e`` the motion is along ``d = -e`` for every signed distance ``s`` (towards the
centre from the ``s > 0`` side, the way a straight-line stop that overshoots continues; our
reading of Fig. 7). The end effector moves
along ``d`` at ``speed`` (``v = speed d / |d|``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterator
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.limits import METHODS, limits_kernel
from jaxcable.parallel import batch_mesh, pad_to
from jaxcable.robot import PER_CABLE_FIELDS, CableRobot

__all__ = [
    "Axis",
    "SweepSpec",
    "Plan",
    "plan",
    "iter_chunks",
    "compute",
    "fibonacci_sphere",
    "line_directions",
    "PARAM_UNITS",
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
#: Distance [m] below which a grid point counts as the target itself (no direction towards
#: it): far below any grid spacing, far above the rounding of coordinates (1e-16 m).
AT_TARGET = 1e-9
#: Items (limit pairs) per chunk: about 50 MB of kernel temporaries in float64, and large
#: enough that the per-chunk overhead (dispatch, a Zarr write) is under 2% of the work.
DEFAULT_CHUNK_ITEMS = 1 << 20


@dataclasses.dataclass(frozen=True)
class Axis:
    """A labelled 1-D coordinate: ``name``, ``values`` (float array) and ``units``."""

    name: str
    values: np.ndarray
    units: str

    def __post_init__(self):
        vals = np.asarray(self.values, dtype=float)
        if vals.ndim != 1 or vals.size == 0:
            raise ValueError(f"{self.name}: expected a non-empty 1-D array, got {vals.shape}")
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"{self.name}: values must be finite")
        object.__setattr__(self, "values", vals)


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
    name: str = "sweep"
    description: str = ""
    text: str = ""
    source: str = ""

    def __post_init__(self):
        if self.rule not in RULES:
            raise ValueError(f"rule: expected one of {RULES}, got {self.rule!r}")
        if self.method not in METHODS or self.method == "zonotope":
            raise ValueError(f"method: expected 'exact' or 'iterative', got {self.method!r}")
        names = [a.name for a in self.axes]
        want = ["distance"] if self.rule == "line" else ["x", "y", "z"]
        if names != want:
            raise ValueError(f"axes: rule {self.rule!r} needs axes {want}, got {names}")
        if self.rule in ("towards", "line"):
            if self.target is None or np.shape(self.target) != (3,):
                raise ValueError(f"target: rule {self.rule!r} needs a (3,) target point")
        if self.rule != "towards":
            dirs = np.asarray(self.directions, dtype=float)
            if dirs.ndim != 2 or dirs.shape[1] != 3 or len(dirs) == 0:
                raise ValueError(f"directions: expected (n, 3) vectors, got {dirs.shape}")
        for p in self.params:
            if p.name not in PARAM_UNITS:
                raise ValueError(f"params: cannot sweep {p.name!r}; known {list(PARAM_UNITS)}")
        if len({p.name for p in self.params}) != len(self.params):
            raise ValueError("params: a parameter is swept twice")
        if not self.actuator or len(set(self.actuator)) != len(self.actuator):
            raise ValueError(f"actuator: expected distinct booleans, got {self.actuator}")
        if self.method == "iterative" and False in self.actuator:
            raise ValueError(
                "actuator: the iterative method always includes actuator dynamics; "
                "use actuator = [true] or method = 'exact'"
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
        h = hashlib.sha256()

        def add(x):
            h.update(np.ascontiguousarray(np.asarray(x, dtype=float)).tobytes())

        for leaf in jax.tree_util.tree_leaves(self.robot):
            add(leaf)
        h.update(
            json.dumps(
                [self.broken, self.rule, self.method, list(self.actuator), self.dims,
                 list(self.shape), self.speed]
            ).encode()
        )  # fmt: skip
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
        raise ValueError(f"n: expected at least 1 direction, got {n}")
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


# --------------------------------------------------------------------------- layout


@dataclasses.dataclass(frozen=True)
class Plan:
    r"""The chunk layout of a sweep: the full ``shape``, the ``chunk`` shape (1 along the
    parameter and actuator dimensions) and the C-ordered grid of chunks."""

    shape: tuple[int, ...]
    chunk: tuple[int, ...]

    @property
    def grid(self) -> tuple[int, ...]:
        return tuple(-(-n // c) for n, c in zip(self.shape, self.chunk, strict=True))

    @property
    def n_chunks(self) -> int:
        return math.prod(self.grid)

    @property
    def n_items(self) -> int:
        return math.prod(self.shape)

    def region(self, k: int) -> tuple[slice, ...]:
        """The index region of chunk ``k``."""
        idx = np.unravel_index(k, self.grid)
        return tuple(
            slice(i * c, min((i + 1) * c, n))
            for i, c, n in zip(idx, self.chunk, self.shape, strict=True)
        )

    def items(self, k: int) -> int:
        return math.prod(s.stop - s.start for s in self.region(k))


def plan(spec: SweepSpec, chunk_items: int = DEFAULT_CHUNK_ITEMS) -> Plan:
    r"""Cut the sweep into chunks of at most ``chunk_items`` items (at least one whole
    innermost row: the innermost geometry dimension is never split)."""
    if chunk_items < 1:
        raise ValueError(f"chunk_items: expected a positive integer, got {chunk_items}")
    shape = spec.shape
    n_outer = len(spec.params) + 1
    geom = shape[n_outer:]
    chunk = [1] * n_outer
    # The first geometry dimension k whose inner block fits: 1 before it, as many as fit at k,
    # whole dimensions after it.
    for k in range(len(geom)):
        inner = math.prod(geom[k + 1 :])
        if inner <= chunk_items or k == len(geom) - 1:
            chunk += [1] * k + [max(1, min(geom[k], chunk_items // inner))] + list(geom[k + 1 :])
            break
    return Plan(shape=shape, chunk=tuple(chunk))


# --------------------------------------------------------------------------- evaluation


def _points(rule: str, arrays, target):
    """Positions and directions ``(..., 3)`` over the geometry block of a chunk."""
    if rule == "line":
        e, s = arrays
        r = target[None, None, :] + s[None, :, None] * e[:, None, :]
        return r, jnp.broadcast_to(-e[:, None, :], r.shape)
    xs, ys, zs = arrays[:3]
    grid = jnp.meshgrid(xs, ys, zs, indexing="ij")
    r = jnp.stack(grid, axis=-1)
    if rule == "towards":
        d = target[None, None, None, :] - r
        # Within AT_TARGET of the target the direction is rounding noise: make it zero, so the
        # point is infeasible (NaN) rather than evaluated along an arbitrary direction.
        close = jnp.sum(d * d, axis=-1, keepdims=True) < AT_TARGET**2
        return r, jnp.where(close, 0.0, d)
    dirs = arrays[3]
    shape = r.shape[:3] + dirs.shape
    d = jnp.broadcast_to(dirs[None, None, None], shape)
    return jnp.broadcast_to(r[:, :, :, None, :], shape), d


@partial(
    jax.jit,
    static_argnames=("rule", "param_names", "broken", "actuator", "method", "sharding"),
)
def _chunk_kernel(
    robot, arrays, target, param_values, speed, *, rule, param_names, broken, actuator, method,
    sharding,
):  # fmt: skip
    r"""Limits over one chunk's geometry block for one set of parameter values."""
    changes = {}
    for name, value in zip(param_names, param_values, strict=True):
        if name == "speed":
            speed = value
        else:
            changes[name] = value
    if changes:
        m = robot.n_cables
        robot = robot.replace(
            **{k: (jnp.broadcast_to(v, (m,)) if k in PER_CABLE_FIELDS else v)
               for k, v in changes.items()}
        )  # fmt: skip
    r, d = _points(rule, arrays, target)
    block = r.shape[:-1]
    n = math.prod(block)
    r, d = r.reshape(n, 3), d.reshape(n, 3)
    dn = jnp.sqrt(jnp.sum(d * d, axis=-1, keepdims=True))
    v = speed * d / jnp.where(dn > 0, dn, 1.0)
    if sharding is not None:
        # Pad to a multiple of the device count (repeating a valid sample) and split the batch
        # over the mesh; XLA propagates the sharding through the elementwise kernel.
        size = pad_to(n, sharding.mesh.devices.size)

        def place(x):
            x = jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)]) if size > n else x
            return jax.lax.with_sharding_constraint(x, sharding)

        r, d, v = place(r), place(d), place(v)
    b = None if broken is None else jnp.asarray(broken)
    kernel = partial(limits_kernel, actuator=actuator, method=method)
    out = jax.vmap(lambda r_, d_, v_: kernel(robot, r_, d_, v_, b))(r, d, v)
    return tuple(x[:n].reshape(block) for x in out)


def _batch_sharding(devices):
    devs = jax.local_devices() if devices is None else list(devices)
    if len(devs) < 2:
        return None
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(batch_mesh(devs), PartitionSpec("batch"))


def _pad_first(x: np.ndarray, n: int) -> np.ndarray:
    """Pad the first axis to ``n`` by repeating the last entry (valid inputs, sliced off)."""
    if len(x) == n:
        return x
    return np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


def iter_chunks(
    spec: SweepSpec,
    layout: Plan,
    chunks: list[int] | None = None,
    *,
    devices=None,
) -> Iterator[tuple[int, tuple[slice, ...], tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    r"""Evaluate chunks (default: all, in order) and yield ``(k, region, (a_min, a_max,
    feasible))`` with NumPy arrays of the region's shape.

    Every chunk is padded to the full chunk shape, so each variant compiles once; the next
    chunk is dispatched before the current one is copied back, so host work (writing) overlaps
    the device work. Memory is bounded by two chunks.
    """
    chunks = list(range(layout.n_chunks)) if chunks is None else list(chunks)
    n_outer = len(spec.params) + 1
    geo = spec.geometry_arrays()
    robot = jax.tree_util.tree_map(jnp.asarray, spec.robot)
    dtype = robot.anchors.dtype
    target = jnp.asarray(np.zeros(3) if spec.target is None else spec.target, dtype)
    sharding = _batch_sharding(devices)
    names = tuple(p.name for p in spec.params)

    def dispatch(k):
        region = layout.region(k)
        outer, inner = region[:n_outer], region[n_outer:]
        values = tuple(
            jnp.asarray(p.values[s.start], dtype)
            for p, s in zip(spec.params, outer[:-1], strict=True)
        )
        arrays = tuple(
            jnp.asarray(_pad_first(a[s], c), dtype)
            for a, s, c in zip(geo, inner, layout.chunk[n_outer:], strict=True)
        )
        out = _chunk_kernel(
            robot, arrays, target, values, jnp.asarray(spec.speed, dtype),
            rule=spec.rule, param_names=names, broken=spec.broken,
            actuator=bool(spec.actuator[outer[-1].start]), method=spec.method,
            sharding=sharding,
        )  # fmt: skip
        return k, region, out

    pending = None
    for k in chunks:
        nxt = dispatch(k)
        if pending is not None:
            yield _collect(pending, n_outer)
        pending = nxt
    if pending is not None:
        yield _collect(pending, n_outer)


def _collect(pending, n_outer):
    k, region, out = pending
    inner = tuple(slice(0, s.stop - s.start) for s in region[n_outer:])
    shape = tuple(s.stop - s.start for s in region)
    return k, region, tuple(np.asarray(x)[inner].reshape(shape) for x in out)


def compute(spec: SweepSpec, chunk_items: int = DEFAULT_CHUNK_ITEMS, *, devices=None):
    r"""Evaluate a whole sweep in memory; returns the labelled :class:`xarray.Dataset` (the
    same layout and attributes as a store written by :func:`jaxcable.store.run_sweep`)."""
    from jaxcable.store import dataset_from_arrays

    layout = plan(spec, chunk_items)
    a_min = np.full(layout.shape, np.nan, spec.dtype)
    a_max = np.full(layout.shape, np.nan, spec.dtype)
    feasible = np.zeros(layout.shape, bool)
    for _, region, (lo, hi, ok) in iter_chunks(spec, layout, devices=devices):
        a_min[region], a_max[region], feasible[region] = lo, hi, ok
    return dataset_from_arrays(spec, a_min, a_max, feasible, chunk_items=chunk_items)
