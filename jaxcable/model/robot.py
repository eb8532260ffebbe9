r"""The point-mass cable robot model (paper section 2, Table 1).

A :class:`CableRobot` is an immutable PyTree: every float (anchors, mass, gravity, tension
bounds and the actuator parameters of eq. 4) is a leaf that ``jax.grad`` and ``jax.vmap``
reach. Per-cable quantities are stored with shape ``(m,)`` whatever the user passed (a scalar is
broadcast), so kernels never branch on how a parameter was given.

Cable numbering: code indexes cables from 0; the paper's (inferred) cable 1..4 are indices
0..3 with anchors at the corners (0,0,h), (L1,0,h), (L1,L2,h), (0,L2,h)
(``shared/PAPER-NOTES.md``). User-facing text says "cable i+1".

Motor speed and power limits (optional, off by default: ``omega_0 = p_max = +inf``): at motor
speed ``omega`` the torque bounds shrink to :func:`torque_bounds` (docs/conventions.md,
"Motor speed and power limits").
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxcable.errors import InputError, UnknownFieldError

__all__ = [
    "CableRobot",
    "make_robot",
    "paper_robot",
    "validate_robot",
    "frame_bounds",
    "robot_dict",
    "check_in_frame",
    "PER_CABLE_FIELDS",
    "SPEED_FIELDS",
    "motor_speed",
    "speed_torque_bounds",
    "torque_bounds",
]

#: Fields that hold one value per cable (shape ``(m,)``).
PER_CABLE_FIELDS = (
    "tau_min",
    "tau_max",
    "rho",
    "jm",
    "b",
    "c_min",
    "c_max",
    "omega_0",
    "p_max",
)
#: The motor speed and power limits: positive, ``+inf`` (the default) switches them off.
SPEED_FIELDS = ("omega_0", "p_max")

# Table 1 of the paper; rho from PAPER-NOTES.md (Table 1 omits it).
PAPER_L1, PAPER_L2, PAPER_H = 2.4, 1.6, 1.0
PAPER_DEFAULTS: dict[str, Any] = dict(
    anchors=[
        [0.0, 0.0, PAPER_H],
        [PAPER_L1, 0.0, PAPER_H],
        [PAPER_L1, PAPER_L2, PAPER_H],
        [0.0, PAPER_L2, PAPER_H],
    ],
    mass=3.0,
    gravity=[0.0, 0.0, -9.81],
    tau_min=5.0,
    tau_max=50.0,
    # Largest drum radius at which |c| <= 2 N m holds tau_max = 50 N statically (notes).
    rho=0.04,
    jm=5e-4,
    b=1.6e-3,
    c_min=-2.0,
    c_max=2.0,
    # No speed or power limit (the paper's motors): the torque bounds hold at every speed.
    omega_0=np.inf,
    p_max=np.inf,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CableRobot:
    r"""A suspended or fully constrained point-mass robot with ``m`` cables and actuators.

    Attributes (SI units):
        anchors: ``(m, 3)`` pulley exit points a_i [m] (eq. 28).
        mass: ``()`` end-effector mass m [kg].
        gravity: ``(3,)`` gravitational acceleration g [m/s^2]; the weight is G = m g (eq. 15).
        tau_min, tau_max: ``(m,)`` tension bounds of every live cable [N].
        rho: ``(m,)`` drum radius [m] (eq. 6).
        jm: ``(m,)`` motor inertia [kg m^2] (eq. 4).
        b: ``(m,)`` motor viscous friction [N m s] (eq. 4).
        c_min, c_max: ``(m,)`` motor torque bounds [N m]. A pulling motor has negative torque
            (eq. 7 convention of the notes), so ``c_min`` is the pulling limit. They are the
            stall torques of the torque-speed line below.
        omega_0: ``(m,)`` motor no-load speed [rad/s]: the torque a motor gives in the direction
            of its motion falls linearly from the stall torque at rest to zero at
            ``|omega| = omega_0`` (:func:`torque_bounds`). ``+inf`` (default): no speed limit.
        p_max: ``(m,)`` motor power limit [W]: ``|c omega| <= p_max``. ``+inf`` (default): none.
    """

    anchors: jax.Array
    mass: jax.Array
    gravity: jax.Array
    tau_min: jax.Array
    tau_max: jax.Array
    rho: jax.Array
    jm: jax.Array
    b: jax.Array
    c_min: jax.Array
    c_max: jax.Array
    omega_0: jax.Array
    p_max: jax.Array

    @property
    def n_cables(self) -> int:
        """Number of cables ``m`` (static: it comes from the array shape)."""
        return self.anchors.shape[-2]

    def replace(self, **changes: Any) -> CableRobot:
        """A copy with some fields changed (values are coerced and broadcast as in
        :func:`make_robot`, and validated when concrete; a failed check names a changed field).

        With new ``anchors`` of another cable count, per-cable fields that are not changed and
        hold one value for every cable are broadcast to the new count; differing per-cable
        values must be given again."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        unknown = set(changes) - set(fields)
        if unknown:
            raise UnknownFieldError(
                f"unknown robot field(s) {sorted(unknown)}; known: {sorted(fields)}",
                field=sorted(unknown)[0],
            )
        if "anchors" in changes:
            m_new = np.shape(changes["anchors"])[0] if np.ndim(changes["anchors"]) == 2 else None
            if m_new is not None and m_new != self.n_cables:
                for name in PER_CABLE_FIELDS:
                    if name in changes:
                        continue
                    value = _concrete(fields[name])
                    if value is not None and np.all(value == value.reshape(-1)[0]):
                        fields[name] = value.reshape(-1)[0]
                    else:
                        raise InputError(
                            f"anchors: {m_new} anchors, but {name} has one value per cable for "
                            f"{self.n_cables} cables; give {name} for the new cables too",
                            field="anchors",
                        )
        fields.update(changes)
        return make_robot(**fields, _changed=tuple(changes))


def _as_float(x: Any) -> jax.Array:
    """Coerce to a JAX float array (keeps the dtype of float inputs, tracers included)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _concrete(x: Any) -> np.ndarray | None:
    """``x`` as a NumPy array, or None if it is a tracer (checks are skipped under tracing)."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def make_robot(
    *,
    anchors: Any,
    mass: Any,
    gravity: Any,
    tau_min: Any,
    tau_max: Any,
    rho: Any,
    jm: Any,
    b: Any,
    c_min: Any,
    c_max: Any,
    omega_0: Any = np.inf,
    p_max: Any = np.inf,
    _changed: tuple[str, ...] = (),
) -> CableRobot:
    r"""Build a :class:`CableRobot`, broadcasting per-cable scalars to shape ``(m,)``.

    Every argument may be a Python number, a NumPy/JAX array or a JAX tracer. Concrete values
    are validated (:func:`validate_robot`); traced values are not (they cannot be inspected).
    ``omega_0`` and ``p_max`` (motor speed and power limits) default to ``+inf``: off.

    Raises:
        InputError: (a ``ValueError``) a field has the wrong shape or an invalid value; the
            message names it.
    """
    anchors = _as_float(anchors)
    if anchors.ndim != 2 or anchors.shape[1] != 3:
        raise InputError(
            f"anchors: expected shape (m, 3), got {tuple(anchors.shape)}", field="anchors"
        )
    m = anchors.shape[0]
    if m < 3:
        raise InputError(
            f"anchors: a cable robot needs at least 3 cables, got {m}", field="anchors"
        )
    dtype = anchors.dtype
    mass = _as_float(mass).astype(dtype)
    if mass.shape != ():
        raise InputError(f"mass: expected a scalar, got shape {tuple(mass.shape)}", field="mass")
    gravity = _as_float(gravity).astype(dtype)
    if gravity.shape != (3,):
        raise InputError(
            f"gravity: expected shape (3,), got {tuple(gravity.shape)}", field="gravity"
        )
    per_cable = {}
    for name, value in dict(
        tau_min=tau_min,
        tau_max=tau_max,
        rho=rho,
        jm=jm,
        b=b,
        c_min=c_min,
        c_max=c_max,
        omega_0=omega_0,
        p_max=p_max,
    ).items():
        arr = _as_float(value).astype(dtype)
        if arr.shape not in ((), (m,)):
            raise InputError(
                f"{name}: expected a scalar or one value per cable (shape ({m},)), "
                f"got shape {tuple(arr.shape)}",
                field=name,
            )
        per_cable[name] = jnp.broadcast_to(arr, (m,))
    robot = CableRobot(anchors=anchors, mass=mass, gravity=gravity, **per_cable)
    validate_robot(robot, changed=_changed)
    return robot


def validate_robot(robot: CableRobot, *, changed: tuple[str, ...] = ()) -> None:
    r"""Check the values of a robot whose leaves are concrete; raise :class:`InputError` naming
    the field and what is expected. Traced leaves are skipped.

    Checks: finite values (``omega_0`` and ``p_max`` may be ``+inf``: off); positive mass, drum
    radius, no-load speed and power limit; non-negative inertia and friction;
    ``0 <= tau_min <= tau_max``; ``c_min < c_max``; anchors that are distinct and not all on
    one line (coplanar anchors, the suspended robot, are valid). A pairwise check that fails
    names the field in ``changed`` (the one the caller just set) where there is one."""

    def check(name: str, ok: Any, expected: str, value: Any) -> None:
        if ok is not None and not bool(np.all(ok)):
            raise InputError(
                f"{name}: expected {expected}, got {np.asarray(value).tolist()}", field=name
            )

    vals = {f.name: _concrete(getattr(robot, f.name)) for f in dataclasses.fields(robot)}
    for name, v in vals.items():
        if name in SPEED_FIELDS:
            ok = None if v is None else ~np.isnan(v) & (v > 0)
            check(name, ok, "positive values (inf: no limit)", v)
            continue
        check(name, None if v is None else np.isfinite(v), "finite values", v)
    mass, rho = vals["mass"], vals["rho"]
    check("mass", None if mass is None else mass > 0, "a positive mass [kg]", mass)
    check("rho", None if rho is None else rho > 0, "a positive drum radius [m]", rho)
    for name in ("jm", "b"):
        v = vals[name]
        check(name, None if v is None else v >= 0, "non-negative values", v)
    g = vals["gravity"]
    check("gravity", None if g is None else np.linalg.norm(g) > 0, "a non-zero vector", g)
    lo, hi = vals["tau_min"], vals["tau_max"]
    if lo is not None:
        check("tau_min", lo >= 0, "non-negative tensions [N]", lo)
    for low, high, strict, unit in (
        ("tau_min", "tau_max", False, "N"),
        ("c_min", "c_max", True, "N m"),
    ):
        lo, hi = vals[low], vals[high]
        if lo is None or hi is None:
            continue
        ok = lo < hi if strict else lo <= hi
        if high in changed and low not in changed:
            rel = ">" if strict else ">="
            check(high, ok, f"{high} {rel} {low} ({low} = {lo.tolist()} {unit})", hi)
        else:
            rel = "<" if strict else "<="
            check(low, ok, f"{low} {rel} {high} ({high} = {hi.tolist()} {unit})", lo)
    a = vals["anchors"]
    if a is not None:
        dist = np.linalg.norm(a[:, None, :] - a[None, :, :], axis=-1)
        i, j = np.triu_indices(a.shape[0], k=1)
        close = dist[i, j] < 1e-9
        if np.any(close):
            k = int(np.argmax(close))
            raise InputError(
                f"anchors: anchors {i[k]} and {j[k]} (cables {i[k] + 1} and {j[k] + 1}) "
                f"coincide at {a[i[k]].tolist()}; every cable needs its own anchor",
                field="anchors",
            )
        # All anchors on one line: the cables cannot span a plane, let alone R^3.
        spread = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
        if spread[1] <= 1e-9 * max(spread[0], 1e-300):
            raise InputError(
                f"anchors: all {a.shape[0]} anchors lie on one line ({a.tolist()}); the cables "
                "cannot hold the end effector: place them on a plane (suspended) or in space",
                field="anchors",
            )


def paper_robot(**overrides: Any) -> CableRobot:
    r"""The robot of the paper's Table 1 with the anchors and drum radius of the notes.

    Keyword overrides (any of ``anchors`` ``(m, 3)``, ``mass``, ``gravity``, ``tau_min``,
    ``tau_max``, ``rho``, ``jm``, ``b``, ``c_min``, ``c_max``, ``omega_0``, ``p_max``) replace
    the defaults and may be JAX values, tracers included, so that
    ``jax.grad(lambda rho: f(paper_robot(rho=rho)))`` works. Changing ``anchors`` changes the
    number of cables.
    """
    unknown = set(overrides) - set(PAPER_DEFAULTS)
    if unknown:
        raise UnknownFieldError(
            f"paper_robot: unknown override(s) {sorted(unknown)}; known: {sorted(PAPER_DEFAULTS)}",
            field=sorted(unknown)[0],
        )
    return make_robot(**{**PAPER_DEFAULTS, **overrides})


def robot_dict(robot: CableRobot) -> dict:
    """The robot's fields as plain lists (the ``robot`` attribute of stores; ``omega_0`` and
    ``p_max`` are ``inf`` where off, which JSON writes as ``Infinity``)."""
    return {f.name: np.asarray(getattr(robot, f.name)).tolist() for f in dataclasses.fields(robot)}


def frame_bounds(robot: CableRobot) -> tuple[np.ndarray, np.ndarray]:
    r"""The frame: the anchors' bounding box ``(lo, hi)`` (``(3,)`` each) [m]. A point is
    inside the frame when ``lo <= x, y <= hi`` and ``z < hi_z`` (below the highest anchor)."""
    a = np.asarray(robot.anchors, float)
    return a.min(axis=0), a.max(axis=0)


def check_two_broken(m: int, field: str) -> None:
    r"""Raise :class:`InputError` (naming ``field``) if two broken cables of an ``m``-cable
    robot leave fewer than 3 live: the one refusal of pairs on small robots (study files,
    study specs, failure cases, the rollout)."""
    if m - 2 < 3:
        raise InputError(
            f"{field}: {m} cables with two broken leave {m - 2} live; at least 3 are needed",
            fix="break one cable only, or use a robot with 5 or more cables",
            field=field,
        )


def check_in_frame(robot: CableRobot, p: Any, field: str, what: str) -> None:
    r"""Raise :class:`InputError` (naming ``field``) unless ``p`` ``(3,)`` is finite and inside
    the frame (:func:`frame_bounds`); ``what`` names the point in the fix ("the safe pose")."""
    p = np.asarray(p, float)
    if p.shape != (3,):
        raise InputError(
            f"{field}: expected a point [x, y, z] in m, got shape {p.shape}", field=field
        )
    if not np.all(np.isfinite(p)):
        raise InputError(f"{field}: expected finite coordinates, got {p.tolist()}", field=field)
    lo, hi = frame_bounds(robot)
    if not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and p[2] < hi[2]):
        raise InputError(
            f"{field}: the point {p.tolist()} is outside the frame (x in [{lo[0]:g}, {hi[0]:g}], "
            f"y in [{lo[1]:g}, {hi[1]:g}], z < {hi[2]:g} m)",
            fix=f"move {what} inside it",
            field=field,
        )


def motor_speed(rho: Any, u_dot_v: Any) -> jax.Array:
    r"""Motor speed ``omega = l'/rho = -(u . v)/rho`` [rad/s] (eqs. 6, 12; ``u`` towards the
    anchor): positive while the cable pays out, the direction of positive torque (eq. 5)."""
    return -u_dot_v / rho


def speed_torque_bounds(
    c_min: Any, c_max: Any, omega_0: Any, p_max: Any, omega: Any
) -> tuple[jax.Array, jax.Array]:
    r"""The torque bounds ``(c_min_eff, c_max_eff)`` of a motor turning at ``omega`` [rad/s]
    (elementwise; docs/conventions.md, "Motor speed and power limits").

    Torque-speed line: the torque in the direction of motion (motoring, ``c omega > 0``) falls
    linearly from the stall torque at rest to zero at the no-load speed ``omega_0``; the
    braking (regenerating) bound is unchanged by it:

    .. math::
        c_{\max}^{\rm eff} = \min(c_{\max},\ c_{\max}^+ s(\omega^+)),\quad
        c_{\min}^{\rm eff} = \max(c_{\min},\ c_{\min}^- s(\omega^-)),\quad
        s(w) = \max(0, 1 - w/\omega_0),

    with ``x^+ = max(x, 0)``, ``x^- = min(x, 0)`` for the torques and ``omega^+ = max(omega, 0)``,
    ``omega^- = max(-omega, 0)``. Power: ``|c| <= p_max/|omega|`` on both sides
    (``c_max_eff <= p_max/|omega|``, ``c_min_eff >= -p_max/|omega|``). The bounds only ever
    tighten and never cross zero: with ``c_min <= 0 <= c_max``,
    ``c_min_eff <= 0 <= c_max_eff``. ``omega_0 = +inf`` and ``p_max = +inf`` leave the bounds
    bit-identical (and their derivatives finite)."""
    c_min, c_max, omega_0, p_max, omega = (
        jnp.asarray(x) for x in (c_min, c_max, omega_0, p_max, omega)
    )
    zero = jnp.zeros_like(omega)
    speed_on = jnp.isfinite(omega_0)
    w0 = jnp.where(speed_on, omega_0, 1.0)
    s_pos = jnp.where(speed_on, jnp.maximum(1.0 - jnp.maximum(omega, zero) / w0, 0.0), 1.0)
    s_neg = jnp.where(speed_on, jnp.maximum(1.0 - jnp.maximum(-omega, zero) / w0, 0.0), 1.0)
    hi = jnp.minimum(c_max, jnp.maximum(c_max, 0.0) * s_pos)
    lo = jnp.maximum(c_min, jnp.minimum(c_min, 0.0) * s_neg)
    # Power: |c| <= p_max / |omega| (guarded: no division by 0, and no inf * 0 in derivatives).
    speed = jnp.abs(omega)
    power_on = jnp.isfinite(p_max) & (speed > 0)
    cap = jnp.where(
        power_on, jnp.where(jnp.isfinite(p_max), p_max, 1.0) / jnp.where(power_on, speed, 1.0), 0.0
    )
    hi = jnp.where(power_on, jnp.minimum(hi, cap), hi)
    lo = jnp.where(power_on, jnp.maximum(lo, -cap), lo)
    return lo, hi


def torque_bounds(robot: CableRobot, omega: Any) -> tuple[jax.Array, jax.Array]:
    r"""``(c_min_eff, c_max_eff)`` ``(m,)`` of the robot's motors at speeds ``omega`` ``(m,)``
    (:func:`speed_torque_bounds`); ``(c_min, c_max)`` exactly when the limits are off."""
    return speed_torque_bounds(robot.c_min, robot.c_max, robot.omega_0, robot.p_max, omega)
