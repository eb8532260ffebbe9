r"""Failure states for a study: where, how fast, which cable and when the failure happens.

:class:`FailureStates` holds ``n`` states as arrays; :class:`StateSampling` generates them:

* ``sampling = "quasi"`` (default): a seeded low-discrepancy set (the additive recurrence
  ``u_n = frac(s + n alpha)`` with Roberts' generalised golden ratio ``alpha``, shifted by a
  seeded random ``s``: Cranley-Patterson rotation), one dimension per quantity; ``"random"``:
  seeded uniform numbers; ``"grid"``: the product of every quantity's levels.
* positions over a box (``x``, ``y``, ``z`` ranges or levels) or over the robot's **nominal
  workspace** in that box: states where the intact robot cannot be (see
  :func:`in_nominal_workspace`) are not failure states the robot could be in. With ``quasi``
  and ``random`` sampling they are rejected (the sequence goes on until ``count`` states are
  inside); with ``grid`` they are kept and flagged (``in_workspace`` False), and the study
  does not simulate them.
* velocities by a speed range (or levels) and a direction rule (``"sphere"``: uniform over all
  directions; ``"horizontal"``: uniform in the xy-plane; ``"towards_sp"``: from the failure
  position towards the safe pose of the state's broken cable, so that the connecting path is
  trivial and a study isolates the straight line (a state exactly at its SP does not move);
  or fixed unit vectors);
* the broken cable(s) (0-based here; files say 1-based) and the failure time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxcable.errors import InputError
from jaxcable.limits.api import accel_limits
from jaxcable.model.robot import CableRobot, frame_bounds
from jaxcable.recovery.types import FailureCase

__all__ = [
    "FailureStates",
    "Interval",
    "Levels",
    "StateSampling",
    "quasi_random",
    "in_nominal_workspace",
    "towards",
    "SAMPLINGS",
    "DIRECTIONS",
]

SAMPLINGS = ("quasi", "random", "grid")
DIRECTIONS = ("sphere", "horizontal", "towards_sp")


@dataclasses.dataclass(frozen=True)
class FailureStates:
    r"""``n`` failure states: ``r_fail (n, 3)`` [m], ``v_fail (n, 3)`` [m/s], ``t_fail (n,)``
    [s], ``broken (n,)`` (0-based), ``sp (n, 3)`` the safe pose of each state's broken cable,
    and ``in_workspace (n,)`` (False: not a state the intact robot could be in; not
    simulated)."""

    r_fail: np.ndarray
    v_fail: np.ndarray
    t_fail: np.ndarray
    broken: np.ndarray
    sp: np.ndarray
    in_workspace: np.ndarray

    def __post_init__(self):
        n = np.shape(self.t_fail)[0] if np.ndim(self.t_fail) == 1 else -1
        shapes = {
            "r_fail": (n, 3),
            "v_fail": (n, 3),
            "t_fail": (n,),
            "broken": (n,),
            "sp": (n, 3),
            "in_workspace": (n,),
        }
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if n < 1 or value.shape != shape:
                raise InputError(
                    f"{name}: expected shape {shape} for {n} states, got {value.shape}",
                    field=name,
                )
            if name in ("r_fail", "v_fail", "t_fail", "sp") and not np.all(np.isfinite(value)):
                raise InputError(f"{name}: expected finite values", field=name)
        if not np.issubdtype(np.asarray(self.broken).dtype, np.integer):
            raise InputError("broken: expected 0-based integer cable indices", field="broken")
        if np.any(np.asarray(self.t_fail) < 0):
            raise InputError("t_fail: expected non-negative failure times [s]", field="t_fail")

    @property
    def n(self) -> int:
        return int(np.shape(self.t_fail)[0])

    def take(self, idx) -> FailureStates:
        """The states at indices ``idx``."""
        return FailureStates(
            **{f.name: np.asarray(getattr(self, f.name))[idx] for f in dataclasses.fields(self)}
        )

    def cases(self, dtype=None) -> FailureCase:
        """The states as a batched :class:`~jaxcable.recovery.FailureCase` (leading axis
        ``n``)."""
        import jax.numpy as jnp

        dtype = dtype or jnp.result_type(float)
        return FailureCase(
            r_fail=jnp.asarray(self.r_fail, dtype),
            v_fail=jnp.asarray(self.v_fail, dtype),
            t_fail=jnp.asarray(self.t_fail, dtype),
            sp=jnp.asarray(self.sp, dtype),
            broken=jnp.asarray(self.broken, jnp.int32),
        )


@dataclasses.dataclass(frozen=True)
class Interval:
    """A continuous range ``[lo, hi]`` (sampled uniformly; ``num`` levels on a grid)."""

    lo: float
    hi: float
    num: int = 0

    def __post_init__(self):
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo <= self.hi):
            raise InputError(f"expected finite bounds with min <= max, got [{self.lo}, {self.hi}]")

    def levels(self) -> np.ndarray:
        if self.num < 1:
            raise InputError("a grid needs num (the number of levels) for every range")
        return np.linspace(self.lo, self.hi, self.num)

    def sample(self, u: np.ndarray) -> np.ndarray:
        return self.lo + (self.hi - self.lo) * u


@dataclasses.dataclass(frozen=True)
class Levels:
    """Discrete values (sampled uniformly among them)."""

    values: tuple[float, ...]

    def __post_init__(self):
        vals = np.asarray(self.values, float)
        if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
            raise InputError(f"expected a non-empty list of finite values, got {self.values}")

    def levels(self) -> np.ndarray:
        return np.asarray(self.values, float)

    def sample(self, u: np.ndarray) -> np.ndarray:
        vals = self.levels()
        return vals[np.minimum((u * len(vals)).astype(int), len(vals) - 1)]


def _phi(d: int) -> float:
    """Roberts' generalised golden ratio: the positive root of ``x^(d+1) = x + 1``."""
    x = 2.0
    for _ in range(60):
        x = (1.0 + x) ** (1.0 / (d + 1))
    return x


def quasi_random(n: int, dims: int, seed: int, start: int = 0) -> np.ndarray:
    r"""``(n, dims)`` points in ``[0, 1)``: the additive recurrence ``frac(s + k alpha)``,
    ``k = start .. start + n - 1``, with ``alpha_j = phi_d^-(j+1)`` (Roberts' low-discrepancy
    sequence) and a random shift ``s`` drawn from ``seed``."""
    phi = _phi(dims)
    alpha = np.array([phi ** -(j + 1) for j in range(dims)])
    shift = np.random.default_rng(seed).random(dims)
    k = np.arange(start, start + n, dtype=float)[:, None]
    return np.mod(shift[None, :] + k * alpha[None, :], 1.0)


def towards(r, sp, tol: float = 1e-12) -> np.ndarray:
    r"""Unit vectors ``(n, 3)`` from the positions ``r`` towards the safe poses ``sp`` (both
    ``(n, 3)``): ``(sp - r) / |sp - r|``, and zero where ``|sp - r| <= tol`` [m] (a failure at
    the SP: no direction, so no velocity)."""
    d = np.asarray(sp, float) - np.asarray(r, float)
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(norm > tol, d / np.where(norm > tol, norm, 1.0), 0.0)


def _sp_per_state(sp_of: dict, broken) -> np.ndarray:
    """The safe pose of each state's broken cable, ``(n, 3)``."""
    broken = np.asarray(broken)
    sp = np.zeros((broken.shape[0], 3))
    for b in np.unique(broken):
        sp[broken == b] = np.asarray(sp_of[int(b)], float)
    return sp


def in_nominal_workspace(robot: CableRobot, r, v) -> np.ndarray:
    r"""Whether the intact robot can be at ``r`` moving at ``v`` on its nominal straight line
    (zero acceleration) with tensions within ``[tau_min, tau_max]`` and torques (eq. 7, which
    depend on ``v``) within ``[c_min, c_max]``: ``a_min <= 0 <= a_max`` along z with all cables
    and the actuator rows (:func:`jaxcable.accel_limits`). ``(n,)`` bool."""
    r = np.asarray(r, float)
    up = np.broadcast_to([0.0, 0.0, 1.0], r.shape)
    lim = accel_limits(robot, r, up, np.asarray(v, float), broken=None, actuator=True)
    tol = 1e-9
    ok = np.asarray(lim.feasible) & (np.asarray(lim.a_min) <= tol) & (np.asarray(lim.a_max) >= -tol)
    lo, hi = frame_bounds(robot)
    inside = (r[:, 0] >= lo[0]) & (r[:, 0] <= hi[0]) & (r[:, 1] >= lo[1]) & (r[:, 1] <= hi[1])
    return ok & inside & (r[:, 2] < hi[2])


@dataclasses.dataclass(frozen=True)
class StateSampling:
    r"""How to generate the failure states of a study (see the module docstring).

    Attributes:
        x, y, z: position ranges or levels [m].
        speed: speed range or levels [m/s].
        direction: ``"sphere"``, ``"horizontal"``, ``"towards_sp"`` (along ``sp - r_fail``,
            the safe pose of the state's broken cable; zero velocity where ``r_fail`` is the
            SP) or fixed vectors ``(k, 3)`` (normalised).
        time: failure time range or levels [s].
        broken: the broken cables (0-based); states cycle through them (quasi, random) or take
            each (grid).
        sampling: ``"quasi"``, ``"random"`` or ``"grid"``; count: states for quasi / random;
            seed: the seed of the random shift / the random numbers.
        region: ``"workspace"`` (the nominal workspace within the box) or ``"box"``.
    """

    x: Interval | Levels
    y: Interval | Levels
    z: Interval | Levels
    speed: Interval | Levels
    direction: str | np.ndarray
    time: Interval | Levels
    broken: tuple[int, ...]
    sampling: str = "quasi"
    count: int = 1000
    seed: int = 0
    region: str = "workspace"

    def __post_init__(self):
        if self.sampling not in SAMPLINGS:
            raise InputError(
                f"sampling: expected one of {SAMPLINGS}, got {self.sampling!r}", field="sampling"
            )
        if self.region not in ("workspace", "box"):
            raise InputError(
                f"region: expected 'workspace' or 'box', got {self.region!r}", field="region"
            )
        if self.sampling != "grid" and (
            isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 1
        ):
            raise InputError(
                f"count: expected a positive integer, got {self.count!r}", field="count"
            )
        if isinstance(self.direction, str):
            if self.direction not in DIRECTIONS:
                raise InputError(
                    f"direction: expected one of {DIRECTIONS} or a list of vectors, got "
                    f"{self.direction!r}",
                    field="direction",
                )
        else:
            d = np.asarray(self.direction, float)
            if d.ndim != 2 or d.shape[1] != 3 or not np.all(np.linalg.norm(d, axis=1) > 0):
                raise InputError(
                    "direction: expected non-zero vectors [[dx, dy, dz], ...]", field="direction"
                )
        if not self.broken:
            raise InputError("broken: expected at least one broken cable", field="broken")
        speeds = self.speed.levels() if isinstance(self.speed, Levels) else [self.speed.lo]
        if np.min(speeds) < 0:
            raise InputError("speed: expected non-negative speeds [m/s]", field="speed")
        times = self.time.levels() if isinstance(self.time, Levels) else [self.time.lo]
        if np.min(times) < 0:
            raise InputError("time: expected non-negative failure times [s]", field="time")

    def _directions(self, u1, u2, r, sp) -> np.ndarray:
        """Unit directions ``(n, 3)`` from the uniforms ``u1``, ``u2`` (sphere, horizontal,
        fixed vectors) or from the positions ``r`` and safe poses ``sp`` (towards_sp: zero
        where ``r`` is the SP)."""
        if isinstance(self.direction, str) and self.direction == "towards_sp":
            return towards(r, sp)
        if isinstance(self.direction, str):
            phi = 2.0 * np.pi * u2
            if self.direction == "sphere":
                cz = 1.0 - 2.0 * u1
                s = np.sqrt(np.maximum(1.0 - cz * cz, 0.0))
                return np.stack([s * np.cos(phi), s * np.sin(phi), cz], axis=-1)
            return np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
        d = np.asarray(self.direction, float)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        return d[np.minimum((u1 * len(d)).astype(int), len(d) - 1)]

    def _from_uniform(self, u: np.ndarray, sp_of: dict) -> dict[str, np.ndarray]:
        r = np.stack([self.x.sample(u[:, 0]), self.y.sample(u[:, 1]), self.z.sample(u[:, 2])], -1)
        broken = np.asarray(self.broken)[
            np.minimum((u[:, 7] * len(self.broken)).astype(int), len(self.broken) - 1)
        ]
        sp = _sp_per_state(sp_of, broken)
        v = self.speed.sample(u[:, 3])[:, None] * self._directions(u[:, 4], u[:, 5], r, sp)
        return {"r_fail": r, "v_fail": v, "t_fail": self.time.sample(u[:, 6]), "broken": broken}

    def _grid(self, sp_of: dict) -> dict[str, np.ndarray]:
        to_sp = isinstance(self.direction, str) and self.direction == "towards_sp"
        if isinstance(self.direction, str) and not to_sp:
            raise InputError(
                'direction: a grid needs fixed direction vectors or "towards_sp", got '
                f"{self.direction!r}",
                field="direction",
            )
        if to_sp:
            dirs = np.zeros((1, 3))  # one level; the directions follow from r and the SP
        else:
            dirs = np.asarray(self.direction, float)
            dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        axes = [
            np.asarray(self.broken),
            self.z.levels(),
            self.y.levels(),
            self.x.levels(),
            self.speed.levels(),
            np.arange(len(dirs)),
            self.time.levels(),
        ]
        mesh = np.meshgrid(*axes, indexing="ij")
        b, z, y, x, s, di, t = (m.ravel() for m in mesh)
        r = np.stack([x, y, z], -1)
        b = b.astype(int)
        d = towards(r, _sp_per_state(sp_of, b)) if to_sp else dirs[di.astype(int)]
        return {"r_fail": r, "v_fail": s[:, None] * d, "t_fail": t, "broken": b}

    def generate(self, robot: CableRobot, sp_of: dict[int, np.ndarray]) -> FailureStates:
        r"""The states for ``robot``; ``sp_of`` maps each broken cable (0-based) to its safe
        pose ``(3,)``."""
        missing = sorted(set(self.broken) - set(sp_of))
        if missing:
            raise InputError(
                f"sp: no safe pose for broken cable(s) {[b + 1 for b in missing]} (1-based)",
                field="sp",
            )
        if self.sampling == "grid":
            vals = self._grid(sp_of)
            if self.region == "workspace":
                ok = in_nominal_workspace(robot, vals["r_fail"], vals["v_fail"])
            else:
                ok = np.ones(len(vals["t_fail"]), bool)
        else:
            vals, ok = self._sampled(robot, sp_of)
        broken = np.asarray(vals["broken"], np.int64)
        sp = _sp_per_state(sp_of, broken)
        return FailureStates(
            r_fail=vals["r_fail"],
            v_fail=vals["v_fail"],
            t_fail=np.asarray(vals["t_fail"], float),
            broken=broken,
            sp=sp,
            in_workspace=ok,
        )

    def _sampled(self, robot, sp_of):
        n = self.count
        dims = 8

        def draw(start, size):
            if self.sampling == "quasi":
                return quasi_random(size, dims, self.seed, start)
            rng = np.random.default_rng([self.seed, start])
            return rng.random((size, dims))

        if self.region == "box":
            vals = self._from_uniform(draw(0, n), sp_of)
            return vals, np.ones(n, bool)
        # Rejection in sequence order: the first n candidates inside the nominal workspace.
        kept: list[dict] = []
        have, start, size = 0, 0, max(2 * n, 256)
        for _ in range(40):
            vals = self._from_uniform(draw(start, size), sp_of)
            ok = in_nominal_workspace(robot, vals["r_fail"], vals["v_fail"])
            kept.append({k: v[ok] for k, v in vals.items()})
            have += int(ok.sum())
            start += size
            if have >= n:
                break
        if have < n:
            raise InputError(
                f"region: only {have} of {start} sampled states lie in the robot's nominal "
                f"workspace; the box or the speeds leave too few to draw {n}",
                fix="widen the box, lower the speeds or use region = 'box'",
                field="region",
            )
        vals = {k: np.concatenate([d[k] for d in kept])[:n] for k in kept[0]}
        return vals, np.ones(n, bool)
