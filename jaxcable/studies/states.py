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

**Index-addressable.** :meth:`StateSampling.lazy` gives :class:`SampledStates`: the states of
rows ``[i, j)`` computed from the spec alone (:meth:`SampledStates.rows`), bitwise equal to rows
``i:j`` of the whole table (:meth:`StateSampling.generate`), so that a study of any size starts
at once and each chunk makes its own states:

* a box region (and every grid) is addressable as it is: the quasi row ``k`` is the sequence's
  ``k``-th point, the random row ``k`` the ``k``-th 8 numbers of the seed's stream (PCG64 jumps
  there: ``advance``), the grid row ``k`` the ``k``-th point of the product (C order);
* rejection makes a row depend on the rows before it, so the rows inside the nominal workspace
  are made in **blocks** of :data:`BLOCK_STATES` rows: block ``b`` holds rows
  ``[b B, (b + 1) B)``, the first candidates of its own stream that lie inside (quasi: the
  sequence from index ``b 2^32``, its shift computed exactly; random: the stream of
  ``SeedSequence([seed, 0], spawn_key=(b,))``). Block 0 is the stream of 0.3 (the sequence
  from 0; ``default_rng([seed, 0])``), so a study of up to :data:`BLOCK_STATES` states keeps the
  states of 0.3, and the states of a smaller ``count`` are the first rows of a larger one.
  Candidates are tested in rounds of :data:`ROUND_STATES` at fixed offsets in their block (one
  compiled shape; each candidate's verdict computed in the same batch whoever asks).
"""

from __future__ import annotations

import collections
import dataclasses
import json
from fractions import Fraction

import numpy as np

from jaxcable.chunks import array_hasher
from jaxcable.errors import InputError
from jaxcable.limits.api import accel_limits
from jaxcable.model.robot import CableRobot, frame_bounds
from jaxcable.recovery.types import FailureCase

__all__ = [
    "FailureStates",
    "SampledStates",
    "StateColumn",
    "PAIR_COORDS",
    "failure_key",
    "failure_name",
    "state_columns",
    "state_coords",
    "BLOCK_STATES",
    "ROUND_STATES",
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
#: Rows per block of :class:`SampledStates` (the unit in which states are made; the rows inside
#: the nominal workspace: the first candidates of the block's own stream). 2^16: every quasi
#: study of up to 65,536 states keeps the states of 0.3; a block is ~6 MB.
BLOCK_STATES = 2**16
#: Candidates per workspace test: one compiled shape (each new shape costs ~7 s of XLA:CPU
#: compilation; 16,384 candidates take ~0.05 s to test once compiled).
ROUND_STATES = 2**14
#: Block ``b`` of a quasi study draws the R-sequence from index ``b * 2^32`` (no block needs
#: 2^32 candidates, so blocks never share a point).
_QUASI_STRIDE = 2**32
#: A block gives up after this many candidates per state it needs (0.3: 40 rounds of 2 n).
_CANDIDATES_PER_STATE = 80
#: The fingerprint tag of the block scheme (a change of scheme changes every big study).
_SCHEME = f"blocks/1:{BLOCK_STATES}:{ROUND_STATES}:{_QUASI_STRIDE}"


@dataclasses.dataclass(frozen=True)
class FailureStates:
    r"""``n`` failure states: ``r_fail (n, 3)`` [m], ``v_fail (n, 3)`` [m/s], ``t_fail (n,)``
    [s], ``broken (n,)`` (0-based), ``sp (n, 3)`` the safe pose of each state's broken cable,
    and ``in_workspace (n,)`` (False: not a state the intact robot could be in; not
    simulated). Studies of two failures (issue 17) add ``broken2 (n,)`` (0-based; -1: no
    second failure), ``t_fail2 (n,)`` [s] (its time; ``t_fail`` for both at once) and
    ``sp2 (n, 3)`` (the safe pose after it; see :class:`~jaxcable.recovery.FailureCase`)."""

    r_fail: np.ndarray
    v_fail: np.ndarray
    t_fail: np.ndarray
    broken: np.ndarray
    sp: np.ndarray
    in_workspace: np.ndarray
    broken2: np.ndarray | None = None
    t_fail2: np.ndarray | None = None
    sp2: np.ndarray | None = None

    def __post_init__(self):
        n = np.shape(self.t_fail)[0] if np.ndim(self.t_fail) == 1 else -1
        shapes = {
            "r_fail": (n, 3),
            "v_fail": (n, 3),
            "t_fail": (n,),
            "broken": (n,),
            "sp": (n, 3),
            "in_workspace": (n,),
            "broken2": (n,),
            "t_fail2": (n,),
            "sp2": (n, 3),
        }
        second = [getattr(self, f) is None for f in ("broken2", "t_fail2", "sp2")]
        if any(second) and not all(second):
            raise InputError(
                "broken2: a second failure needs broken2, t_fail2 and sp2 together",
                field="broken2",
            )
        for name, shape in shapes.items():
            if getattr(self, name) is None:
                continue
            value = np.asarray(getattr(self, name))
            if n < 1 or value.shape != shape:
                raise InputError(
                    f"{name}: expected shape {shape} for {n} states, got {value.shape}",
                    field=name,
                )
            floats = ("r_fail", "v_fail", "t_fail", "sp", "t_fail2", "sp2")
            if name in floats and not np.all(np.isfinite(value)):
                raise InputError(f"{name}: expected finite values", field=name)
        if not np.issubdtype(np.asarray(self.broken).dtype, np.integer):
            raise InputError("broken: expected 0-based integer cable indices", field="broken")
        if np.any(np.asarray(self.t_fail) < 0):
            raise InputError("t_fail: expected non-negative failure times [s]", field="t_fail")

    @property
    def n(self) -> int:
        return int(np.shape(self.t_fail)[0])

    @property
    def two_failures(self) -> bool:
        """Whether the states carry a second failure (``broken2``, ``t_fail2``, ``sp2``)."""
        return self.broken2 is not None

    @property
    def latest_failure(self) -> float:
        """The latest failure time [s] (the second failures' included)."""
        t = np.max(self.t_fail)
        return float(t if self.broken2 is None else max(t, np.max(self.t_fail2)))

    @property
    def cables(self) -> np.ndarray:
        """The broken cables the states take (0-based; second failures included)."""
        b = np.asarray(self.broken)
        if self.broken2 is not None:
            b = np.concatenate([b, np.asarray(self.broken2)[np.asarray(self.broken2) >= 0]])
        return np.unique(b)

    def take(self, idx) -> FailureStates:
        """The states at indices ``idx``."""
        return FailureStates(
            **{
                f.name: None
                if getattr(self, f.name) is None
                else np.asarray(getattr(self, f.name))[idx]
                for f in dataclasses.fields(self)
            }
        )

    def cases(self, dtype=None) -> FailureCase:
        """The states as a batched :class:`~jaxcable.recovery.FailureCase` (leading axis
        ``n``)."""
        import jax.numpy as jnp

        dtype = dtype or jnp.result_type(float)
        two = self.broken2 is not None
        return FailureCase(
            r_fail=jnp.asarray(self.r_fail, dtype),
            v_fail=jnp.asarray(self.v_fail, dtype),
            t_fail=jnp.asarray(self.t_fail, dtype),
            sp=jnp.asarray(self.sp, dtype),
            broken=jnp.asarray(self.broken, jnp.int32),
            broken2=jnp.asarray(self.broken2, jnp.int32) if two else None,
            t_fail2=jnp.asarray(self.t_fail2, dtype) if two else None,
            sp2=jnp.asarray(self.sp2, dtype) if two else None,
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


def quasi_random(n: int, dims: int, seed: int, start: int = 0, *, block: int = 0) -> np.ndarray:
    r"""``(n, dims)`` points in ``[0, 1)``: the additive recurrence ``frac(s + k alpha)``,
    ``k = start .. start + n - 1``, with ``alpha_j = phi_d^-(j+1)`` (Roberts' low-discrepancy
    sequence) and a random shift ``s`` drawn from ``seed``.

    ``block``: the sequence from index ``block * 2^32`` on (``k`` counted from there): the shift
    becomes ``frac(s + frac(block 2^32 alpha))``, the second term exact (``alpha`` is a binary
    fraction; float64 products ``k alpha`` would lose ~3 digits at ``k ~ 10^13``)."""
    phi = _phi(dims)
    alpha = np.array([phi ** -(j + 1) for j in range(dims)])
    shift = np.random.default_rng(seed).random(dims)
    if block:
        offset = [float((Fraction(float(a)) * (block * _QUASI_STRIDE)) % 1) for a in alpha]
        shift = np.mod(shift + np.asarray(offset), 1.0)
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


def failure_key(entry):
    r"""A broken set as a key of ``sp_of``: a cable index (one failure) or a pair ``(a, b)``
    (two: ``a`` first, ``b`` at the same time or later)."""
    if isinstance(entry, (tuple, list, np.ndarray)):
        return tuple(int(x) for x in entry)
    return int(entry)


def failure_name(key) -> str:
    """A broken set as files and tables name it, 1-based: ``"3"`` or ``"1-2"``."""
    key = failure_key(key)
    return str(key + 1) if isinstance(key, int) else f"{key[0] + 1}-{key[1] + 1}"


def _failure_columns(sets, which, delay, t_fail, sp_of) -> dict[str, np.ndarray]:
    r"""The broken-set columns of states drawing set ``which`` of ``sets`` (indices), with the
    second failure ``delay`` [s] after the first (pairs only; None: one-failure states): the
    first cable, its SP and, with pairs, ``broken2``, ``t_fail2`` and ``sp2``. A pair's SP is
    that of the pair when both fail at once, else its first cable's until the second fails."""
    keys = [failure_key(e) for e in sets]
    n = len(which)
    first = np.array([k if isinstance(k, int) else k[0] for k in keys], np.int64)[which]
    if not any(isinstance(k, tuple) for k in keys):
        return {"broken": first, "sp": _sp_per_state(sp_of, first)}
    second = np.array([-1 if isinstance(k, int) else k[1] for k in keys], np.int64)[which]
    delay = np.zeros(n) if delay is None else np.where(second >= 0, delay, 0.0)
    sp, sp2 = np.zeros((n, 3)), np.zeros((n, 3))
    for i, k in enumerate(keys):
        rows = which == i
        if isinstance(k, int):
            sp[rows] = sp2[rows] = sp_of[k]
            continue
        sp2[rows] = sp_of[k]
        later = rows & (delay > 0)
        sp[rows & ~later] = sp_of[k]
        if later.any():
            sp[later] = sp_of[k[0]]
    return {
        "broken": first,
        "sp": sp,
        "broken2": second,
        "t_fail2": np.asarray(t_fail, float) + delay,
        "sp2": sp2,
    }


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
        broken: the broken sets (0-based): a cable index each, or a pair ``(a, b)`` of two
            broken cables (``a`` first); states cycle through them (quasi, random) or take
            each (grid).
        second_delay: with pairs, the time from the first failure to the second [s] (the
            study dimension ``second_failure_time``; None: both at once). A ninth uniform
            (quasi, random) or a last grid axis.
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
    second_delay: Interval | Levels | None = None

    def __post_init__(self):
        object.__setattr__(self, "broken", tuple(failure_key(b) for b in self.broken))
        for b in self.broken:
            if isinstance(b, tuple) and (len(b) != 2 or b[0] == b[1]):
                raise InputError(
                    f"broken: a pair of broken cables needs two different cables, got "
                    f"{[x + 1 for x in b]} (1-based)",
                    field="broken",
                )
        if self.second_delay is not None and not self.has_pairs:
            raise InputError(
                "second_failure_time: a second failure needs pairs of broken cables, e.g. "
                "broken = [[1, 2]]",
                field="second_failure_time",
            )
        if self.second_delay is not None:
            d = self.second_delay
            lows = d.levels() if isinstance(d, Levels) else [d.lo]
            if np.min(lows) < 0:
                raise InputError(
                    "second_failure_time: expected non-negative times after the first failure [s]",
                    field="second_failure_time",
                )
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

    def needed_poses(self) -> list:
        """The keys of the safe poses the states need: every broken set, and with a later
        second failure the first cable of every pair."""
        keys = [failure_key(b) for b in self.broken]
        if self.second_delay is not None:
            keys += [k[0] for k in keys if isinstance(k, tuple)]
        return list(dict.fromkeys(keys))

    @property
    def has_pairs(self) -> bool:
        """Whether some broken set is a pair (the states carry a second failure)."""
        return any(isinstance(failure_key(b), tuple) for b in self.broken)

    @property
    def dims(self) -> int:
        """Uniforms per state: 8, and a ninth for the second failure's time."""
        return 8 if self.second_delay is None else 9

    def _from_uniform(self, u: np.ndarray, sp_of: dict) -> dict[str, np.ndarray]:
        r = np.stack([self.x.sample(u[:, 0]), self.y.sample(u[:, 1]), self.z.sample(u[:, 2])], -1)
        which = np.minimum((u[:, 7] * len(self.broken)).astype(int), len(self.broken) - 1)
        t = self.time.sample(u[:, 6])
        delay = None if self.second_delay is None else self.second_delay.sample(u[:, 8])
        cols = _failure_columns(self.broken, which, delay, t, sp_of)
        v = self.speed.sample(u[:, 3])[:, None] * self._directions(u[:, 4], u[:, 5], r, cols["sp"])
        return {"r_fail": r, "v_fail": v, "t_fail": t, **cols}

    def _grid_axes(self) -> tuple[list[np.ndarray], np.ndarray, bool]:
        """The grid's axes (C order: cable, z, y, x, speed, direction, time), its unit
        directions and whether they follow from ``r`` and the SP (``towards_sp``)."""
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
            np.arange(len(self.broken)),  # the broken set (its index)
            self.z.levels(),
            self.y.levels(),
            self.x.levels(),
            self.speed.levels(),
            np.arange(len(dirs)),
            self.time.levels(),
        ]
        if self.second_delay is not None:
            axes.append(self.second_delay.levels())
        return axes, dirs, to_sp

    def _grid(self, sp_of: dict, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)`` of the grid: the product of the levels in C order."""
        axes, dirs, to_sp = self._grid_axes()
        idx = np.unravel_index(np.arange(start, stop), [len(a) for a in axes])
        b, z, y, x, s, di, t, *delay = (a[i] for a, i in zip(axes, idx, strict=True))
        r = np.stack([x, y, z], -1)
        cols = _failure_columns(self.broken, b.astype(int), delay[0] if delay else None, t, sp_of)
        d = towards(r, cols["sp"]) if to_sp else dirs[di.astype(int)]
        return {"r_fail": r, "v_fail": s[:, None] * d, "t_fail": t, **cols}

    @property
    def n_states(self) -> int:
        """The number of states: ``count``, or the grid's number of points."""
        if self.sampling != "grid":
            return self.count
        axes, _, _ = self._grid_axes()
        return int(np.prod([len(a) for a in axes]))

    def _uniforms(self, block: int, start: int, size: int) -> np.ndarray:
        r"""``(size, 8)`` uniforms of candidates ``start ..`` of ``block``'s stream (block 0:
        the stream of 0.3, whose candidate ``k`` is row ``k`` of a box study)."""
        k = self.dims
        if self.sampling == "quasi":
            return quasi_random(size, k, self.seed, start, block=block)
        # One float64 takes one PCG64 output: candidate k starts 8 k outputs in.
        key = np.random.SeedSequence([self.seed, 0], spawn_key=(block,) if block else ())
        gen = np.random.Generator(np.random.PCG64(key))
        gen.bit_generator.advance(k * start)
        return gen.random((size, k))

    def lazy(self, robot: CableRobot, sp_of: dict[int, np.ndarray]) -> SampledStates:
        r"""The states for ``robot``, made on demand (:class:`SampledStates`, rows from the
        spec alone); ``sp_of`` maps each broken cable (0-based) to its safe pose ``(3,)``."""
        return SampledStates(self, robot, sp_of)

    def generate(self, robot: CableRobot, sp_of: dict[int, np.ndarray]) -> FailureStates:
        r"""All the states for ``robot`` at once (``self.lazy(robot, sp_of).table()``); ``sp_of``
        maps each broken cable (0-based) to its safe pose ``(3,)``."""
        return self.lazy(robot, sp_of).table()


_FIELDS = tuple(f.name for f in dataclasses.fields(FailureStates))


@dataclasses.dataclass(frozen=True, eq=False)
class SampledStates:
    r"""The states of a :class:`StateSampling` for one robot, made block by block on demand
    (see the module docstring): :meth:`rows` and :meth:`take` give a :class:`FailureStates`
    of the rows asked for, computed from the spec alone (a few recent blocks are kept);
    :attr:`n` and the checks need no states. The array attributes (``r_fail``, ...) and
    :meth:`cases` make the whole table (for small studies: tuning, in-memory runs);
    ``in_workspace`` of a quasi or random study is all True (a read-only view, no table).
    Pickles without its cache."""

    sampling: StateSampling
    robot: CableRobot | None
    sp_of: dict

    def __post_init__(self):
        import jax

        sp_of = {failure_key(b): np.asarray(p, float) for b, p in self.sp_of.items()}
        missing = sorted(set(self.sampling.needed_poses()) - set(sp_of), key=str)
        if missing:
            names = [b + 1 if isinstance(b, int) else [x + 1 for x in b] for b in missing]
            raise InputError(
                f"sp: no safe pose for broken cable(s) {names} (1-based)",
                field="sp",
            )
        if self.sampling.sampling == "grid":
            self.sampling._grid_axes()  # a grid's direction rule, checked now
        object.__setattr__(self, "sp_of", sp_of)
        # Host arrays: the robot travels to workers as NumPy (see jaxcable.runs.results).
        object.__setattr__(self, "robot", jax.tree_util.tree_map(np.asarray, self.robot))
        object.__setattr__(self, "_n", self.sampling.n_states)
        self._reset()
        if self.sampling.sampling != "grid" and self.sampling.region == "workspace":
            self._block(0)  # too few states inside the workspace: an error now, not mid-run

    def _reset(self):
        import threading

        object.__setattr__(self, "_blocks", collections.OrderedDict())
        object.__setattr__(self, "_lock", threading.Lock())
        object.__setattr__(self, "_table", None)

    def __getstate__(self):
        return {"sampling": self.sampling, "robot": self.robot, "sp_of": self.sp_of}

    def __setstate__(self, state):
        for key, value in state.items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "_n", self.sampling.n_states)
        self._reset()

    @property
    def n(self) -> int:
        return self._n

    @property
    def latest_failure(self) -> float:
        """The latest failure time the sampling can give [s] (its time range's maximum, plus
        the latest second failure's delay)."""

        def top(q):
            return float(np.max(q.levels())) if isinstance(q, Levels) else float(q.hi)

        d = self.sampling.second_delay
        return top(self.sampling.time) + (0.0 if d is None else top(d))

    @property
    def two_failures(self) -> bool:
        """Whether the states carry a second failure (some broken set is a pair)."""
        return self.sampling.has_pairs

    @property
    def cables(self) -> np.ndarray:
        """The broken cables the states take (0-based; both of every pair)."""
        keys = [failure_key(b) for b in self.sampling.broken]
        return np.unique([c for k in keys for c in ((k,) if isinstance(k, int) else k)])

    #: Blocks kept (a chunk may straddle two; the engine looks one chunk ahead).
    _KEEP = 3

    def _block(self, b: int) -> dict[str, np.ndarray]:
        """The arrays of block ``b``: rows ``[b B, min((b + 1) B, n))``."""
        with self._lock:
            if b in self._blocks:
                self._blocks.move_to_end(b)
                return self._blocks[b]
        lo = b * BLOCK_STATES
        hi = min(lo + BLOCK_STATES, self.n)
        smp = self.sampling
        if smp.sampling == "grid":
            vals = smp._grid(self.sp_of, lo, hi)
            ok = self._grid_in_workspace(vals) if smp.region == "workspace" else None
        elif smp.region == "box":
            vals = smp._from_uniform(smp._uniforms(0, lo, hi - lo), self.sp_of)
            ok = None
        else:
            vals = self._accepted(b, hi - lo)
            ok = None
        block = {
            "r_fail": vals["r_fail"],
            "v_fail": vals["v_fail"],
            "t_fail": np.asarray(vals["t_fail"], float),
            "broken": np.asarray(vals["broken"], np.int64),
            "sp": vals["sp"],
            "in_workspace": np.ones(hi - lo, bool) if ok is None else ok,
        }
        if "broken2" in vals:
            block.update({k: vals[k] for k in ("broken2", "t_fail2", "sp2")})
        with self._lock:
            self._blocks[b] = block
            while len(self._blocks) > self._KEEP:
                self._blocks.popitem(last=False)
        return block

    def _accepted(self, b: int, q: int) -> dict[str, np.ndarray]:
        """The first ``q`` candidates of block ``b``'s stream inside the nominal workspace,
        tested in rounds of :data:`ROUND_STATES` at fixed offsets."""
        smp = self.sampling
        rounds = max(1, -(-_CANDIDATES_PER_STATE * q // ROUND_STATES))
        kept: list[dict] = []
        have = 0
        for r in range(rounds):
            vals = smp._from_uniform(smp._uniforms(b, r * ROUND_STATES, ROUND_STATES), self.sp_of)
            ok = in_nominal_workspace(self.robot, vals["r_fail"], vals["v_fail"])
            kept.append({k: v[ok] for k, v in vals.items()})
            have += int(ok.sum())
            if have >= q:
                return {k: np.concatenate([d[k] for d in kept])[:q] for k in kept[0]}
        rows = f" (rows {b * BLOCK_STATES:,} on)" if b else ""
        raise InputError(
            f"region: only {have} of {rounds * ROUND_STATES} sampled states lie in the robot's "
            f"nominal workspace{rows}; the box or the speeds leave too few to draw {q}",
            fix="widen the box, lower the speeds or use region = 'box'",
            field="region",
        )

    def _grid_in_workspace(self, vals) -> np.ndarray:
        """The workspace test of a grid block in windows of :data:`ROUND_STATES` rows (at fixed
        offsets: blocks start at multiples of it; the last window padded with its last row)."""
        r, v = vals["r_fail"], vals["v_fail"]
        ok = np.empty(len(r), bool)
        for w in range(0, len(r), ROUND_STATES):
            rw, vw = r[w : w + ROUND_STATES], v[w : w + ROUND_STATES]
            pad = ((0, ROUND_STATES - len(rw)), (0, 0))
            res = in_nominal_workspace(
                self.robot, np.pad(rw, pad, mode="edge"), np.pad(vw, pad, mode="edge")
            )
            ok[w : w + len(rw)] = np.asarray(res)[: len(rw)]
        return ok

    def take(self, idx) -> FailureStates:
        """The states at indices ``idx`` (integers, negative from the end, or a mask)."""
        idx = np.asarray(idx)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise IndexError(f"a mask of {idx.shape} for {self.n} states")
            idx = np.flatnonzero(idx)
        idx = np.where(idx < 0, idx + self.n, idx).astype(np.int64).reshape(-1)
        if np.any((idx < 0) | (idx >= self.n)):
            raise IndexError(f"state indices out of range for {self.n} states")
        out: dict[str, np.ndarray] = {}
        blocks = idx // BLOCK_STATES
        for b in np.unique(blocks):
            sel = blocks == b
            block = self._block(int(b))
            local = idx[sel] - int(b) * BLOCK_STATES
            for name, arr in block.items():
                if name not in out:
                    out[name] = np.empty((len(idx), *arr.shape[1:]), arr.dtype)
                out[name][sel] = arr[local]
        if not out:  # no rows: FailureStates says so
            return FailureStates(**{k: np.zeros((0,)) for k in _FIELDS[:6]})
        return FailureStates(**out)

    def rows(self, start: int, stop: int) -> FailureStates:
        """The states of rows ``[start, stop)``."""
        return self.take(np.arange(start, stop))

    def table(self) -> FailureStates:
        """All the states (kept once made): the table of :meth:`StateSampling.generate`."""
        if self._table is None:
            object.__setattr__(self, "_table", self.rows(0, self.n))
        return self._table

    @property
    def r_fail(self) -> np.ndarray:
        return self.table().r_fail

    @property
    def v_fail(self) -> np.ndarray:
        return self.table().v_fail

    @property
    def t_fail(self) -> np.ndarray:
        return self.table().t_fail

    @property
    def broken(self) -> np.ndarray:
        return self.table().broken

    @property
    def sp(self) -> np.ndarray:
        return self.table().sp

    @property
    def broken2(self) -> np.ndarray | None:
        return self.table().broken2 if self.two_failures else None

    @property
    def t_fail2(self) -> np.ndarray | None:
        return self.table().t_fail2 if self.two_failures else None

    @property
    def sp2(self) -> np.ndarray | None:
        return self.table().sp2 if self.two_failures else None

    @property
    def in_workspace(self) -> np.ndarray:
        if self.sampling.sampling != "grid" or self.sampling.region == "box":
            return np.broadcast_to(np.True_, (self.n,))
        return self.table().in_workspace

    def cases(self, dtype=None) -> FailureCase:
        return self.table().cases(dtype)

    def digest(self) -> str:
        """SHA-256 of what determines the states: the sampling, the scheme, the safe poses and
        the robot (the fingerprint of a study too big to hash its states)."""
        smp = self.sampling

        def quantity(q):
            if isinstance(q, Interval):
                return {"lo": float(q.lo), "hi": float(q.hi), "num": int(q.num)}
            return {"levels": [float(v) for v in q.values]}

        direction = smp.direction
        if not isinstance(direction, str):
            direction = np.asarray(direction, float).tolist()
        definition = {
            "scheme": _SCHEME,
            **{k: quantity(getattr(smp, k)) for k in ("x", "y", "z", "speed", "time")},
            "direction": direction,
            "broken": [b if isinstance(b, int) else list(b) for b in smp.broken],
            "sampling": smp.sampling,
            "count": int(smp.count),
            "seed": int(smp.seed),
            "region": smp.region,
            "n": self.n,
        }
        if smp.second_delay is not None:
            definition["second_delay"] = quantity(smp.second_delay)
        h, add = array_hasher()
        h.update(json.dumps(definition, sort_keys=True).encode())
        for b in sorted(self.sp_of, key=str):
            h.update(str(b).encode())
            add(self.sp_of[b])
        if self.robot is not None:
            import jax

            for leaf in jax.tree_util.tree_leaves(self.robot):
                add(leaf)
        return h.hexdigest()


# --------------------------------------------------------------------------- store coordinates

#: The per-state coordinates of a study: name -> (dims, dtype, fill, attrs). The fill is what a
#: store's chunk not yet computed reads as.
STATE_COORDS = {
    "state": (("state",), np.dtype(np.int64), -1, {"long_name": "failure state index"}),
    "r_fail": (
        ("state", "axis"),
        np.dtype(float),
        np.nan,
        {"units": "m", "long_name": "position at the failure"},
    ),
    "v_fail": (
        ("state", "axis"),
        np.dtype(float),
        np.nan,
        {"units": "m/s", "long_name": "velocity at the failure"},
    ),
    "t_fail": (("state",), np.dtype(float), np.nan, {"units": "s", "long_name": "failure time"}),
    "broken": (("state",), np.dtype(np.int32), 0, {"long_name": "broken cable (1-based)"}),
    "sp": (("state", "axis"), np.dtype(float), np.nan, {"units": "m", "long_name": "safe pose"}),
    "in_workspace": (
        ("state",),
        np.dtype(bool),
        False,
        {"long_name": "in the nominal (4-cable) workspace"},
    ),
}


#: The coordinates of a study of two failures (after :data:`STATE_COORDS`).
PAIR_COORDS = {
    "broken2": (
        ("state",),
        np.dtype(np.int32),
        0,
        {"long_name": "second broken cable (1-based; 0: none)"},
    ),
    "t_fail2": (
        ("state",),
        np.dtype(float),
        np.nan,
        {"units": "s", "long_name": "second failure time"},
    ),
    "sp2": (
        ("state", "axis"),
        np.dtype(float),
        np.nan,
        {"units": "m", "long_name": "safe pose after the second failure"},
    ),
}


def _coords_of(states) -> dict:
    return {**STATE_COORDS, **(PAIR_COORDS if states.two_failures else {})}


def state_columns(states, start: int, stop: int) -> dict[str, np.ndarray]:
    r"""The per-state coordinates (:data:`STATE_COORDS`) of rows ``[start, stop)`` of
    ``states`` (:class:`FailureStates` or :class:`SampledStates`), as a store holds them:
    ``state`` the row index, ``broken`` 1-based ``int32``."""
    if isinstance(states, SampledStates):
        st = states.rows(start, stop)
    else:
        st = states.take(slice(start, stop))
    out = {
        "state": np.arange(start, stop, dtype=np.int64),
        "r_fail": np.asarray(st.r_fail, float),
        "v_fail": np.asarray(st.v_fail, float),
        "t_fail": np.asarray(st.t_fail, float),
        "broken": np.asarray(st.broken, np.int32) + 1,
        "sp": np.asarray(st.sp, float),
        "in_workspace": np.asarray(st.in_workspace, bool),
    }
    if states.two_failures:
        n = stop - start
        b2 = np.full(n, -1) if st.broken2 is None else np.asarray(st.broken2)
        out["broken2"] = b2.astype(np.int32) + 1
        out["t_fail2"] = np.asarray(st.t_fail if st.t_fail2 is None else st.t_fail2, float)
        out["sp2"] = np.asarray(st.sp if st.sp2 is None else st.sp2, float)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class StateColumn:
    r"""A per-state coordinate of :class:`SampledStates` that no one holds whole: a store
    creates it empty (its fill) and each chunk writes its rows (:meth:`rows`);
    ``np.asarray`` makes it whole (in-memory results)."""

    states: SampledStates
    name: str

    @property
    def dims(self) -> tuple[str, ...]:
        return _coords_of(self.states)[self.name][0]

    @property
    def dtype(self) -> np.dtype:
        return _coords_of(self.states)[self.name][1]

    @property
    def fill(self):
        return _coords_of(self.states)[self.name][2]

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.states.n, 3) if len(self.dims) == 2 else (self.states.n,)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def __len__(self) -> int:
        return self.states.n

    def rows(self, start: int, stop: int) -> np.ndarray:
        return state_columns(self.states, start, stop)[self.name]

    def __array__(self, dtype=None, copy=None):
        whole = self.rows(0, self.states.n)
        return whole if dtype is None else whole.astype(dtype)


def state_coords(states) -> dict[str, tuple]:
    r"""The coordinates of a study's states in a result layout (name -> ``(dims, values,
    attrs)``: ``state``, ``axis`` and :data:`STATE_COORDS`): arrays for
    :class:`FailureStates`; :class:`StateColumn` for :class:`SampledStates` (written chunk by
    chunk, never made whole)."""
    coords = {}
    whole = None if isinstance(states, SampledStates) else state_columns(states, 0, states.n)
    for name, (dims, _, _, attrs) in _coords_of(states).items():
        values = StateColumn(states, name) if whole is None else whole[name]
        coords[name] = (dims, values, dict(attrs))
        if name == "state":
            coords["axis"] = (
                ("axis",),
                np.arange(3),
                {"long_name": "axis", "flag_meanings": "x y z"},
            )
    return coords
