r"""The recovery's data: a failure (:class:`FailureCase`), the strategy's settings
(:class:`Settings`), the phases (:class:`Phase`), and a rollout's results (:class:`Trajectory`,
:class:`Summary`). PyTrees: every float is a differentiable leaf; sizes, method names and
counts are static fields (they fix shapes and compiled code)."""

from __future__ import annotations

import dataclasses
import enum
from typing import NamedTuple

import jax
import numpy as np

from jaxcable.errors import InputError

__all__ = [
    "FailureCase",
    "Settings",
    "Trajectory",
    "Summary",
    "Phase",
    "PHASES",
    "PLANNING",
    "planning_settings",
]


class Phase(enum.IntEnum):
    """Phase of a rollout (the ``phase`` time series); usable in ``jnp.where``."""

    NOMINAL = 0  # before the failure is detected: the nominal straight motion
    CONNECTING = 1  # the connecting path (section 3.1)
    LINE = 2  # the straight line to the safe pose (sections 3.2-3.3)
    HOLD = 3  # holding at the safe pose after the line


#: Phase names by value (store attributes, plots).
PHASES = tuple(p.name.lower() for p in Phase)
#: The quality bar of the recovery: at the SP within this distance [m] and speed [m/s].
REACHED_POS, REACHED_SPEED = 5e-3, 1e-2


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


def _concrete_float(x) -> np.ndarray | None:
    r"""``x`` as a float NumPy array if it is a concrete float value (a Python float, a NumPy
    or JAX float array), else None: PyTrees are also rebuilt from tracers, ``in_axes`` integers
    and placeholders, which validation must let through."""
    if isinstance(x, bool) or isinstance(x, jax.core.Tracer):
        return None
    if isinstance(x, float):  # not int: in_axes and placeholders are ints
        return np.asarray(x)
    if isinstance(x, np.ndarray | jax.Array) and np.issubdtype(x.dtype, np.floating):
        try:
            return np.asarray(x)
        except Exception:  # noqa: BLE001 - a non-addressable or deleted array: skip
            return None
    return None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FailureCase:
    r"""A failure: cable ``broken`` (0-based, an integer leaf so it can be vmapped) fails at
    ``t_fail`` [s] with the end effector at ``r_fail`` (3,) [m] moving at ``v_fail`` (3,) [m/s];
    the safe pose is ``sp`` (3,) [m].

    Two failures (issue 17, robots of 5 or more cables): cable ``broken2`` fails too, at
    ``t_fail2 >= t_fail`` (None: at ``t_fail``, both at once), and the strategy then re-plans
    from the new live set towards ``sp2`` (None: ``sp``; for two failures at once ``sp`` is
    the safe pose of the pair). ``broken2 = -1`` marks a sample of a batch with no second
    failure. With ``broken2`` None (the default) the rollout is the one-failure program."""

    r_fail: jax.Array
    v_fail: jax.Array
    t_fail: jax.Array
    sp: jax.Array
    broken: jax.Array
    broken2: jax.Array | None = None
    t_fail2: jax.Array | None = None
    sp2: jax.Array | None = None

    def __post_init__(self):
        # Concrete float leaves are checked (batched cases too: a leading axis is allowed);
        # tracers and in_axes placeholders pass. Whether the points suit a robot is checked by
        # :func:`jaxcable.recovery.rollout.check_case`.
        if self.broken2 is None and (self.t_fail2 is not None or self.sp2 is not None):
            raise InputError(
                "broken2: t_fail2 and sp2 describe a second failure; give broken2 (the second "
                "broken cable) with them",
                field="broken2",
            )
        for name in ("r_fail", "v_fail", "sp", "sp2"):
            if getattr(self, name) is None:
                continue
            x = _concrete_float(getattr(self, name))
            if x is not None and (x.ndim < 1 or x.shape[-1] != 3):
                raise InputError(
                    f"{name}: expected a point [x, y, z], got shape {x.shape}", field=name
                )
            if x is not None and not np.all(np.isfinite(x)):
                raise InputError(f"{name}: expected finite values, got {x.tolist()}", field=name)
        t = _concrete_float(self.t_fail)
        if t is not None and not (np.all(np.isfinite(t)) and np.all(t >= 0)):
            raise InputError(
                f"t_fail: expected a finite, non-negative time [s], got {t.tolist()}",
                field="t_fail",
            )
        t2 = None if self.t_fail2 is None else _concrete_float(self.t_fail2)
        if t2 is not None and not np.all(np.isfinite(t2)):
            raise InputError(
                f"t_fail2: expected finite times [s], got {t2.tolist()}", field="t_fail2"
            )
        if t is not None and t2 is not None and not np.all(t2 >= t):
            raise InputError(
                "t_fail2: the second failure cannot come before the first (t_fail2 >= t_fail)",
                field="t_fail2",
            )


#: The planning variants' names, in order (:data:`PLANNING` has their fields).
PLANNING_NAMES = ("actuator", "no_actuator", "iterative")
#: Connecting-path strategies and line-limit methods of :class:`Settings`.
CONNECT_METHODS = ("lp", "iterative")
LIMITS_METHODS = ("exact", "iterative")
_POSITIVE = ("connect_threshold", "max_connect_s", "kp", "kd", "kp_line", "kd_line", "stab_omega")
_NON_NEGATIVE = ("detection_delay", "limits_resolution", "limit_tol")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Settings:
    r"""Strategy and simulation settings. Floats are leaves (differentiable); the rest static.

    Attributes:
        connect_threshold: end of the connecting path, speed orthogonal to d [m/s].
        detection_delay: failure detection delay [s].
        max_connect_s: longest connecting path before the line starts anyway [s].
        kp, kd: PD gains of the nominal and hold phases [1/s^2, 1/s].
        kp_line, kd_line: gains of the line phase (along and across the line).
        limits_resolution: positions along the line are rounded down to this step for the
            acceleration limits [m] (0: exact position).
        stab_omega: constraint stabilisation of the plant [rad/s].
        limit_tol: the one tolerance of the verdict: a limit is violated when exceeded by
            more than ``limit_tol`` times its range (torques ``c_max - c_min``, tensions and
            force shortfalls ``tau_max - tau_min``); sizes are reported raw
            (:mod:`jaxcable.recovery.metrics`).
        connect: ``"lp"`` or ``"iterative"`` (static).
        limits_method: ``"exact"`` or ``"iterative"`` for the line's limits (static).
        actuator: plan with the actuator dynamics (the torque rows of eq. 17) in the line's
            limits and the connecting path (static; False: the paper's previous method, run on
            the same plant with actuators). See :func:`planning_settings`.
        rate: control rate [Hz]; substeps: plant steps per control step; duration: [s]
            (static: they fix the number of steps).
        max_replans: bound on new polynomials on the line (static).
        angles: rotations tried by the iterative connecting path (static).
        variant: None (default: the planning is the static ``connect``, ``limits_method``
            and ``actuator``), or the planning variant as data: an integer leaf, the index of
            a variant in ``variants``, which then overrides those three fields. As data, one
            compiled rollout serves every variant (``lax.switch`` on the batch's one index:
            only the variant's branch runs); a study runs so (:func:`planning_settings` with
            ``among``).
        variants: the names (:data:`PLANNING`) that ``variant`` indexes (static: the
            compiled program holds a branch for each).
    """

    connect_threshold: jax.Array = 0.01
    detection_delay: jax.Array = 0.0
    max_connect_s: jax.Array = 0.5
    kp: jax.Array = 400.0
    kd: jax.Array = 40.0
    kp_line: jax.Array = 400.0
    kd_line: jax.Array = 40.0
    limits_resolution: jax.Array = 0.0
    stab_omega: jax.Array = 200.0
    limit_tol: jax.Array = 0.01
    connect: str = _static("lp")
    limits_method: str = _static("exact")
    actuator: bool = _static(True)
    rate: float = _static(1000.0)
    substeps: int = _static(4)
    duration: float = _static(2.0)
    max_replans: int = _static(3)
    angles: int = _static(7)
    variant: jax.Array | None = None
    variants: tuple = _static(tuple(PLANNING_NAMES))

    def __post_init__(self):
        def bad(field, problem, fix=None):
            raise InputError(f"{field}: {problem}", fix=fix, field=field)

        if self.connect not in CONNECT_METHODS:
            bad("connect", f"expected one of {CONNECT_METHODS}, got {self.connect!r}")
        if self.limits_method not in LIMITS_METHODS:
            bad("limits_method", f"expected one of {LIMITS_METHODS}, got {self.limits_method!r}")
        if not isinstance(self.actuator, bool | np.bool_):
            bad("actuator", f"expected True or False, got {self.actuator!r}")
        if self.limits_method == "iterative" and not self.actuator:
            bad(
                "actuator",
                "the iterative limits always include actuator dynamics",
                fix="use actuator=True or limits_method='exact'",
            )
        for name, lo in (("substeps", 1), ("max_replans", 0), ("angles", 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
                bad(name, f"expected an integer >= {lo}, got {value!r}")
        for name in ("rate", "duration"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (np.isfinite(value) and value > 0)
            ):
                bad(name, f"expected a positive number, got {value!r}")
        if self.duration * self.rate < 1:
            bad("duration", f"{self.duration} s at {self.rate} Hz is less than one control step")
        if not self.variants or any(p not in PLANNING_NAMES for p in self.variants):
            bad("variants", f"expected names among {list(PLANNING_NAMES)}, got {self.variants!r}")
        # Concrete NumPy/JAX values only: PyTree rebuilds pass placeholders and in_axes ints.
        v = self.variant
        if isinstance(v, np.ndarray | np.generic | jax.Array) and not isinstance(
            v, jax.core.Tracer
        ):
            v = np.asarray(v)
            if (
                v.ndim != 0
                or not np.issubdtype(v.dtype, np.integer)
                or not (0 <= int(v) < len(self.variants))
            ):
                bad(
                    "variant",
                    f"expected an integer index into {list(self.variants)}, got {self.variant!r}",
                )
        for name in _POSITIVE + _NON_NEGATIVE:
            x = _concrete_float(getattr(self, name))
            if x is None:
                continue
            ok = np.isfinite(x) & ((x > 0) if name in _POSITIVE else (x >= 0))
            if not np.all(ok):
                kind = "positive" if name in _POSITIVE else "non-negative"
                bad(name, f"expected a finite, {kind} number, got {x.tolist()}")

    @property
    def steps(self) -> int:
        return int(round(self.duration * self.rate))

    @property
    def planning(self) -> str:
        """The planning variant these settings are (:data:`PLANNING`), or ``"custom"``."""
        if self.variant is not None:
            return self.variants[int(self.variant)]
        for name, fields in PLANNING.items():
            if all(getattr(self, k) == v for k, v in fields.items()):
                return name
        return "custom"


#: The planning variants of a failure study: the straight line's limits and the connecting
#: path with actuator dynamics (exact LPs), without them (the paper's previous method, run on
#: the same plant with actuators), and the paper's real-time iterative methods (3.1.2, 3.2.2).
PLANNING = {
    "actuator": {"connect": "lp", "limits_method": "exact", "actuator": True},
    "no_actuator": {"connect": "lp", "limits_method": "exact", "actuator": False},
    "iterative": {"connect": "iterative", "limits_method": "iterative", "actuator": True},
}
assert tuple(PLANNING) == PLANNING_NAMES


def planning_settings(
    settings: Settings, planning: str, *, among: tuple[str, ...] | None = None
) -> Settings:
    """``settings`` with the static fields of the planning variant ``planning``; with ``among``
    (the variants of a study, ``planning`` one of them), the variant as data instead
    (``variant`` its index in ``among``, the static fields those of ``among[0]``), so that the
    variants share one compilation."""
    for name in [planning, *(among or ())]:
        if name not in PLANNING:
            raise InputError(
                f"planning: expected one of {list(PLANNING)}, got {name!r}", field="planning"
            )
    if among is not None:
        among = tuple(among)
        if planning not in among:
            raise InputError(f"planning: {planning!r} is not among {list(among)}", field="planning")
        return dataclasses.replace(
            settings,
            **PLANNING[among[0]],
            variant=np.int32(among.index(planning)),
            variants=among,
        )
    return dataclasses.replace(settings, **PLANNING[planning], variant=None)


class Trajectory(NamedTuple):
    r"""Time series at the control rate (leading axis: steps). ``t`` [s]; ``r``, ``v`` true
    position and velocity (3,); ``r_est``; ``tau`` plant tensions (m,) [N] at the end of the
    control period; ``c`` applied torques (m,) [N m]; ``a_cmd`` (3,); ``phase``; ``lo``, ``hi``
    limits along the line (NaN outside the line phase); ``v_perp`` speed orthogonal to the
    direction of the SP; ``taut`` (m,) bool."""

    t: jax.Array
    r: jax.Array
    v: jax.Array
    r_est: jax.Array
    tau: jax.Array
    c: jax.Array
    a_cmd: jax.Array
    phase: jax.Array
    lo: jax.Array
    hi: jax.Array
    v_perp: jax.Array
    taut: jax.Array


# The metrics of a rollout: made from the metrics table (jaxcable.recovery.metrics).
from jaxcable.recovery.metrics import Summary  # noqa: E402
