r"""Static equilibrium, the residual workspace after a failure, and the safe pose (section 3).

A position is in static equilibrium when tensions exist with ``S tau + m g = 0``: within
``[tau_min, tau_max]`` (``bounded=True``, what the robot can hold), or merely ``tau >= 0`` (the
static equilibrium workspace, SEW, of the paper, ``bounded=False``), the broken cable at zero.
We test it with the exact limits kernel: zero acceleration is admissible along any direction
(``a_min <= 0 <= a_max`` along z with tension rows only).

The paper's safe pose: at a chosen height, the barycentre of the horizontal slice of the
residual SEW. With the paper's anchors and cable 3 broken the slice at z = 0.3 m is the
triangle under the three remaining anchors, barycentre about (0.80, 0.53) m, not the paper's
(0.55, 0.6) (``shared/PAPER-NOTES.md``): both are supported (an explicit safe pose is checked
with :func:`static_equilibrium`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.errors import InputError
from jaxcable.limits.api import accel_limits
from jaxcable.model.robot import CableRobot

__all__ = ["static_equilibrium", "slice_mask", "slice_barycentre"]

#: Stand-in for an unbounded upper tension in the SEW test [multiples of m |g|]: far above any
#: tension a static pose needs, small enough to keep the kernel's rows well scaled.
_UNBOUNDED = 1e6


def _sew_robot(robot: CableRobot) -> CableRobot:
    big = _UNBOUNDED * robot.mass * jnp.sqrt(jnp.sum(robot.gravity**2))
    return robot.replace(tau_min=jnp.zeros_like(robot.tau_min), tau_max=robot.tau_max * 0 + big)


def static_equilibrium(robot: CableRobot, r, broken=None, *, bounded: bool = True) -> jax.Array:
    r"""Whether each position ``r`` ``(..., 3)`` is in static equilibrium (bool ``(...)``);
    ``broken`` is a 0-based cable index or None."""
    rob = robot if bounded else _sew_robot(robot)
    r = jnp.asarray(r)
    up = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], r.dtype), r.shape)
    lim = accel_limits(rob, r, up, broken=broken, actuator=False)
    tol = 1e-9
    return lim.feasible & (lim.a_min <= tol) & (lim.a_max >= -tol)


def slice_mask(robot: CableRobot, z: float, broken=None, *, n: int = 241, bounded: bool = False):
    r"""The horizontal slice at height ``z`` of the (residual) workspace over the anchors'
    bounding box, ``n`` points along x (y in proportion). Returns ``(xs, ys, mask)`` with
    ``mask[i, j]`` for ``(xs[i], ys[j])``.

    Remembered per process for the last :data:`_SLICES_KEPT` inputs (the robot's values, not
    its identity): a study's safe poses, its plots and its checks ask for the same slices, and
    one slice of an 8-cable robot with two cables broken is ~1 s of exact limits (241 x 241
    points)."""
    key = _slice_key(robot, z, broken, n, bounded)
    if key is None:  # traced values: nothing to remember
        return _slice_mask(robot, z, broken, n, bounded)
    if key not in _SLICES:
        if len(_SLICES) >= _SLICES_KEPT:
            _SLICES.pop(next(iter(_SLICES)))
        _SLICES[key] = _slice_mask(robot, z, broken, n, bounded)
    return tuple(a.copy() for a in _SLICES[key])


#: How many slices :func:`slice_mask` remembers (~60 kB each at the default ``n``).
_SLICES_KEPT = 128
_SLICES: dict = {}


def _slice_key(robot, z, broken, n, bounded):
    try:
        leaves, tree = jax.tree_util.tree_flatten(robot)
        arrays = [np.asarray(x) for x in leaves]
        if broken is not None:
            arrays.append(np.asarray(broken))
        values = tuple((str(a.dtype), a.shape, a.tobytes()) for a in arrays)
        x64 = bool(jax.config.jax_enable_x64)  # the precision the kernel runs in
        return (str(tree), values, broken is None, float(z), int(n), bool(bounded), x64)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError, TypeError):
        return None


def _slice_mask(robot, z, broken, n, bounded):
    a = np.asarray(robot.anchors)
    lo, hi = a.min(axis=0), a.max(axis=0)
    ny = max(int(round(n * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-12))), 2)
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], ny)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    r = np.stack([X, Y, np.full_like(X, z)], axis=-1)
    return xs, ys, np.asarray(static_equilibrium(robot, r, broken, bounded=bounded))


def slice_barycentre(
    robot: CableRobot, z: float, broken=None, *, n: int = 241, bounded: bool = False
) -> np.ndarray:
    r"""The safe pose of the paper: ``(x, y, z)`` with ``x, y`` the barycentre of the slice at
    ``z`` (:func:`slice_mask`, area-weighted on the grid). Raises
    :class:`~jaxcable.errors.InputError` if the slice is empty."""
    xs, ys, mask = slice_mask(robot, z, broken, n=n, bounded=bounded)
    if not mask.any():
        raise InputError(
            f"z: the residual workspace has no point at the height z = {z:g} m",
            fix="choose another height",
            field="z",
        )
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return np.array([X[mask].mean(), Y[mask].mean(), z])
