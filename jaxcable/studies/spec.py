r"""What a failure study evaluates: :class:`StudySpec`.

A study rolls out the recovery (:func:`jaxcable.recovery.rollout.rollout`) for many failure
states (:class:`~jaxcable.studies.states.FailureStates`, or
:class:`~jaxcable.studies.states.SampledStates` made chunk by chunk), for each planning variant
(:data:`jaxcable.recovery.types.PLANNING`: ``actuator``, ``no_actuator``, ``iterative``) and
for each value of extra parameter dimensions (any robot float, or any float of the strategy's
:class:`~jaxcable.recovery.Settings`). Dimensions, in this order: one per parameter,
``planning``, ``state``. The spec checks itself when it is built.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np

from jaxcable.chunks import Axis, array_hasher
from jaxcable.errors import InputError
from jaxcable.limits.workspace import static_equilibrium
from jaxcable.model.robot import CableRobot, check_in_frame, check_two_broken
from jaxcable.recovery.types import PLANNING, Settings, planning_settings
from jaxcable.recovery.validate import check_robot_supported
from jaxcable.studies.states import BLOCK_STATES, FailureStates, SampledStates

__all__ = [
    "StudySpec",
    "ROBOT_PARAMS",
    "SETTINGS_PARAMS",
    "PARAM_UNITS",
    "DEFAULT_CHUNK_STATES",
    "DTYPES",
    "check_dtype",
]

#: Robot fields that a study may sweep as a dimension (set for every cable).
ROBOT_PARAMS = {
    "mass": "kg",
    "tau_min": "N",
    "tau_max": "N",
    "rho": "m",
    "jm": "kg m^2",
    "b": "N m s",
    "c_min": "N m",
    "c_max": "N m",
}
#: Strategy floats (:class:`~jaxcable.recovery.Settings` leaves) that a study may sweep.
SETTINGS_PARAMS = {
    "connect_threshold": "m/s",
    "detection_delay": "s",
    "max_connect_s": "s",
    "kp": "1/s^2",
    "kd": "1/s",
    "kp_line": "1/s^2",
    "kd_line": "1/s",
    "limits_resolution": "m",
    "stab_omega": "rad/s",
}
PARAM_UNITS = {**ROBOT_PARAMS, **SETTINGS_PARAMS}
#: States per chunk: large enough to amortise the per-step work of the batch rollout (and to
#: give each of two devices 1024), small enough that a chunk's metrics are a few MB.
DEFAULT_CHUNK_STATES = 2048
#: The float dtypes a study runs in (docs/studies.md gives float32's error against float64).
DTYPES = ("float64", "float32")


def check_dtype(dtype: str) -> str:
    """``dtype`` if it is one of :data:`DTYPES`; otherwise one :class:`InputError`."""
    if dtype not in DTYPES:
        raise InputError(
            f"dtype: expected one of {list(DTYPES)}, got {dtype!r}",
            fix='use dtype="float64" (the default) or dtype="float32"',
            cli_fix="use --dtype float64 (the default) or --dtype float32",
            field="dtype",
        )
    return dtype


@dataclasses.dataclass(frozen=True)
class StudySpec:
    r"""A failure study (units SI).

    Attributes:
        robot: the robot (concrete leaves; 4 to 8 cables: :func:`check_robot_supported`).
        states: the failure states: a table (:class:`FailureStates`) or made on demand
            (:class:`SampledStates`: the spec checks them without making them).
        settings: the strategy and simulation settings (the planning variant's static fields
            are set per variant).
        planning: the planning variants (the ``planning`` dimension).
        params: extra dimensions (robot or settings floats), outermost first.
        sp: the safe pose of each broken cable (0-based index -> ``(3,)``).
        dtype: the float dtype of the rollouts and of the stored metrics (:data:`DTYPES`;
            float32: robot, settings and states are cast to it, see docs/studies.md).
        name, description, text, source: labels and the study file's text and path.
    """

    robot: CableRobot
    states: FailureStates | SampledStates
    settings: Settings
    planning: tuple[str, ...] = ("actuator", "no_actuator", "iterative")
    params: tuple[Axis, ...] = ()
    sp: dict = dataclasses.field(default_factory=dict)
    dtype: str = "float64"
    name: str = "study"
    description: str = ""
    text: str = ""
    source: str = ""

    def __post_init__(self):
        check_dtype(self.dtype)
        check_robot_supported(self.robot)
        m = self.robot.n_cables
        if not self.planning or len(set(self.planning)) != len(self.planning):
            raise InputError(
                f"planning: expected distinct variants, got {self.planning}", field="planning"
            )
        for p in self.planning:
            if p not in PLANNING:
                raise InputError(
                    f"planning: expected some of {list(PLANNING)}, got {p!r}", field="planning"
                )
            if m > 4 and PLANNING[p]["connect"] != "lp":  # before any work, not at compile
                raise InputError(
                    f"planning: the variant {p!r} uses the iterative connecting path, written "
                    f"for 3 live cables; this robot has {m - 1} after the failure",
                    fix="leave it out of planning.variants",
                    field="planning",
                )
        broken = np.asarray(self.states.cables)
        if np.any((broken < 0) | (broken >= m)):
            raise InputError(
                f"broken: expected cables 1..{m} (1-based), got "
                f"{sorted(set((broken + 1).tolist()))}",
                field="broken",
            )
        for b, sp in self.sp.items():
            pair = isinstance(b, tuple)
            name = f"cables {b[0] + 1} and {b[1] + 1}" if pair else f"cable {b + 1}"
            if pair:
                check_two_broken(m, "broken")
            check_in_frame(self.robot, sp, "sp", f"the safe pose of {name}")
            dead = np.isin(np.arange(m), b) if pair else int(b)
            if not bool(static_equilibrium(self.robot, np.asarray(sp, float), dead)):
                raise InputError(
                    f"sp: {np.round(np.asarray(sp), 4).tolist()} is not in the residual static "
                    f"workspace with {name} broken",
                    fix="choose a safe pose inside it",
                    field="sp",
                )
        # Sampled states: the time range's maximum (the latest time they can take).
        if self.states.latest_failure >= self.settings.duration:
            raise InputError(
                f"duration: the simulation ({self.settings.duration:g} s) must last longer than "
                f"the latest failure time ({self.states.latest_failure:g} s)",
                field="duration",
            )
        names = [p.name for p in self.params]
        for p in self.params:
            if p.name not in PARAM_UNITS:
                raise InputError(
                    f"params: cannot sweep {p.name!r}; known {list(PARAM_UNITS)}", field="params"
                )
        if len(set(names)) != len(names):
            raise InputError("params: a parameter is swept twice", field="params")
        for p in self.params:  # every value gives a valid robot / settings (checked now)
            for value in p.values:
                try:
                    self.robot_at({p.name: float(value)})
                    self.settings_at("actuator", {p.name: float(value)})
                except InputError as err:
                    raise InputError(
                        f"params.{p.name} = {value:g}: {err.problem}",
                        fix=err.fix,
                        field=f"params.{p.name}",
                    ) from None

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params) + ("planning", "state")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(p.values) for p in self.params) + (len(self.planning), self.states.n)

    def robot_at(self, values: dict) -> CableRobot:
        """The robot with the robot parameters among ``values`` set."""
        changes = {k: v for k, v in values.items() if k in ROBOT_PARAMS}
        return self.robot.replace(**changes) if changes else self.robot

    def settings_at(self, planning: str, values: dict) -> Settings:
        """The settings of a planning variant with the settings parameters among ``values``."""
        changes = {k: v for k, v in values.items() if k in SETTINGS_PARAMS}
        settings = dataclasses.replace(self.settings, **changes) if changes else self.settings
        return planning_settings(settings, planning)

    def fingerprint(self) -> str:
        """SHA-256 of everything that determines the results (not the labels or the text)."""
        h, add = array_hasher()

        for leaf in jax.tree_util.tree_leaves(self.robot):
            add(leaf)
        for leaf in jax.tree_util.tree_leaves(self.settings):
            add(leaf)
        static = {
            f.name: getattr(self.settings, f.name)
            for f in dataclasses.fields(Settings)
            if f.metadata.get("static")
        }
        h.update(
            json.dumps(
                [static, list(self.planning), list(self.dims), list(self.shape)],
                sort_keys=True,
                default=str,
            ).encode()
        )
        if isinstance(self.states, SampledStates) and self.states.n > BLOCK_STATES:
            # Too many to make just to hash them: what determines them instead.
            h.update(self.states.digest().encode())
        else:
            # The states' values (as 0.3: the stores of studies of one block stay resumable).
            for f in dataclasses.fields(FailureStates):
                if getattr(self.states, f.name) is not None:  # one-failure stores unchanged
                    add(getattr(self.states, f.name))
        for p in self.params:
            h.update(p.name.encode())
            add(p.values)
        if self.dtype != "float64":  # float64 stores of earlier versions stay resumable
            h.update(f"dtype={self.dtype}".encode())
        return h.hexdigest()
