r"""Failure-case files (TOML, ``docs/recovery.md``) into a robot, a
:class:`~jaxcable.recovery.FailureCase` and :class:`~jaxcable.recovery.Settings`.

:func:`load_case` returns a :class:`CaseFile`. The objects validate themselves (and
:func:`jaxcable.recovery.validate.check_case` checks the case against the robot); this module
checks the TOML structure and translates their errors into messages that name the file and key
(or the ``--set`` override), before anything runs.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from jaxcable.errors import InputError
from jaxcable.io.robot_file import robot_table
from jaxcable.io.toml import (
    Source,
    apply_overrides,
    as_bool,
    as_float,
    as_int,
    as_str,
    check_top,
    point,
    read_toml,
    table,
)
from jaxcable.limits.workspace import slice_barycentre
from jaxcable.model.robot import CableRobot, check_two_broken
from jaxcable.recovery.types import CONNECT_METHODS, LIMITS_METHODS, FailureCase, Settings
from jaxcable.recovery.validate import check_case, check_robot_supported

__all__ = [
    "CaseFile",
    "load_case",
    "case_from_dict",
    "settings_from_tables",
    "safe_pose_from_table",
    "CASE_DOC",
    "SETTINGS_KEYMAP",
]

CASE_DOC = "docs/recovery.md"
_TOP = (
    "name",
    "description",
    "robot",
    "failure",
    "safe_pose",
    "second_failure",
    "strategy",
    "control",
    "simulation",
)
STRATEGY_KEYS = (
    "connecting",
    "connect_threshold",
    "detection_delay",
    "max_connect_s",
    "limits",
    "limits_resolution",
    "max_replans",
    "angles",
)
CONTROL_KEYS = ("rate", "kp", "kd", "kp_line", "kd_line")
SIMULATION_KEYS = ("duration", "substeps", "stab_omega", "limit_tol")
#: Settings field -> file key (for errors of :class:`~jaxcable.recovery.Settings`).
SETTINGS_KEYMAP = {
    "connect": ("strategy", "connecting"),
    "limits_method": ("strategy", "limits"),
    **{k: ("strategy", k) for k in STRATEGY_KEYS if k not in ("connecting", "limits")},
    **{k: ("control", k) for k in CONTROL_KEYS},
    **{k: ("simulation", k) for k in SIMULATION_KEYS},
}
#: FailureCase / robot field -> file key (for errors of the case and its checks).
CASE_KEYMAP = {
    "r_fail": ("failure", "position"),
    "v_fail": ("failure", "velocity"),
    "t_fail": ("failure", "time"),
    "sp": ("safe_pose", "position"),
    "broken": ("robot", "broken"),
    "broken2": ("second_failure", "cable"),
    "t_fail2": ("second_failure", "time"),
    "sp2": ("second_failure", "safe_pose", "position"),
    "duration": ("simulation", "duration"),
    "anchors": ("robot", "anchors"),
    "jm": ("robot", "jm"),
}


@dataclasses.dataclass(frozen=True)
class CaseFile:
    r"""A parsed failure-case file.

    Attributes:
        robot, case, settings: what :func:`jaxcable.simulate` takes.
        name, description: labels from the file.
        sp_source: how the safe pose was chosen ("explicit" or the barycentre rule).
        broken_cable: the failing cable, 1-based as in the paper.
        second_cable: the cable of a second failure (``[second_failure]``), 1-based; 0: none.
        text: the file's text (with the overrides appended as comments).
        source: the file's path.
    """

    robot: CableRobot
    case: FailureCase
    settings: Settings
    name: str = "case"
    description: str = ""
    sp_source: str = "explicit"
    broken_cable: int = 3
    second_cable: int = 0
    text: str = ""
    source: str = ""

    @property
    def info(self) -> dict:
        """The labels as a dict (the rollout store's ``case_*`` attributes)."""
        return {
            "name": self.name,
            "description": self.description,
            "sp_source": self.sp_source,
            "broken_cable": self.broken_cable,
            "second_cable": self.second_cable,
            "text": self.text,
            "source": self.source,
        }

    def __iter__(self):
        # Deprecated: loaders returned ``(robot, case, settings, info)`` tuples before 0.2.
        warnings.warn(
            "unpacking load_case(...) as a tuple is deprecated; use .robot, .case, "
            ".settings and .info",
            DeprecationWarning,
            stacklevel=2,
        )
        return iter((self.robot, self.case, self.settings, self.info))


def settings_from_tables(data: dict, source: Source) -> Settings:
    r"""The ``[strategy]``, ``[control]`` and ``[simulation]`` tables as
    :class:`~jaxcable.recovery.Settings` (defaults for what is absent)."""
    strat = table(data, "strategy", STRATEGY_KEYS, source)
    ctrl = table(data, "control", CONTROL_KEYS, source)
    sim = table(data, "simulation", SIMULATION_KEYS, source)
    kw: dict[str, Any] = {}
    if "connecting" in strat:
        kw["connect"] = as_str(strat, "connecting", source, ("strategy",), CONNECT_METHODS)
    if "limits" in strat:
        kw["limits_method"] = as_str(strat, "limits", source, ("strategy",), LIMITS_METHODS)
    for key in ("connect_threshold", "max_connect_s"):
        if key in strat:
            kw[key] = as_float(strat, key, source, ("strategy",), positive=True)
    for key in ("detection_delay", "limits_resolution"):
        if key in strat:
            kw[key] = as_float(strat, key, source, ("strategy",), nonneg=True)
    if "max_replans" in strat:
        kw["max_replans"] = as_int(strat, "max_replans", source, ("strategy",), lo=0)
    if "angles" in strat:
        kw["angles"] = as_int(strat, "angles", source, ("strategy",), lo=2)
    for key in CONTROL_KEYS:
        if key in ctrl:
            kw[key] = as_float(ctrl, key, source, ("control",), positive=True)
    if "duration" in sim:
        kw["duration"] = as_float(sim, "duration", source, ("simulation",), positive=True)
    if "substeps" in sim:
        kw["substeps"] = as_int(sim, "substeps", source, ("simulation",))
    if "stab_omega" in sim:
        kw["stab_omega"] = as_float(sim, "stab_omega", source, ("simulation",), positive=True)
    if "limit_tol" in sim:
        kw["limit_tol"] = as_float(sim, "limit_tol", source, ("simulation",), nonneg=True)
    try:
        return Settings(**kw)
    except InputError as err:
        raise source.wrap(err, (), SETTINGS_KEYMAP) from None


def safe_pose_from_table(
    tab: dict, robot: CableRobot, broken: int | tuple[int, ...], source: Source, keys=("safe_pose",)
) -> tuple[np.ndarray, str]:
    r"""A ``[safe_pose]`` table (``position = [x, y, z]`` or ``height = z`` with ``bounded``)
    for the 1-based ``broken`` cable (or cables, a tuple: the slice of their residual
    workspace): returns ``(sp, how)``."""
    if ("position" in tab) == ("height" in tab):
        raise source.error(
            keys,
            "give exactly one of position = [x, y, z] (explicit) or height = z (the "
            "barycentre of the residual workspace's slice, as the paper)",
        )
    bounded = as_bool(tab, "bounded", source, keys) if "bounded" in tab else False
    if "position" in tab:
        return point(tab["position"], source, (*keys, "position")), "explicit"
    z = as_float(tab, "height", source, keys)
    try:
        dead = (
            np.isin(np.arange(robot.n_cables), np.asarray(broken) - 1)
            if isinstance(broken, tuple)
            else broken - 1
        )
        sp = slice_barycentre(robot, z, dead, bounded=bounded)
    except InputError as err:
        raise source.wrap(err, keys, {"z": "height"}) from None
    return sp, f"barycentre of the {'bounded' if bounded else 'SEW'} slice at z = {z:g} m"


SAFE_POSE_KEYS = ("position", "height", "bounded")


def _second_failure(
    data: dict, robot: CableRobot, broken: int, t_fail: float, source: Source
) -> tuple[int, float, np.ndarray, str] | None:
    r"""The ``[second_failure]`` table (``cable``, ``time`` [s], a ``safe_pose`` table for the
    pair): ``(cable, time, sp2, how)``, or None when the file has none."""
    if "second_failure" not in data:
        return None
    keys = ("second_failure",)
    sec = table(
        data,
        "second_failure",
        ("cable", "time", "safe_pose"),
        source,
        ("cable", "time", "safe_pose"),
    )
    m = robot.n_cables
    try:
        check_two_broken(m, "cable")
    except InputError as err:
        raise source.wrap(err, keys) from None
    cable = as_int(sec, "cable", source, keys)
    if not 1 <= cable <= m:
        raise source.error((*keys, "cable"), f"expected a cable number 1..{m}, got {cable}")
    if cable == broken:
        raise source.error(
            (*keys, "cable"),
            f"the second failure's cable must differ from the first (robot.broken = {broken})",
        )
    t_fail2 = as_float(sec, "time", source, keys, nonneg=True)
    if t_fail2 < t_fail:
        raise source.error(
            (*keys, "time"),
            f"the second failure at {t_fail2:g} s comes before the first ({t_fail:g} s); give "
            "a time >= failure.time (equal: both at once)",
        )
    skeys = (*keys, "safe_pose")
    tab = table(sec, "safe_pose", SAFE_POSE_KEYS, source, keys=skeys)
    sp2, how = safe_pose_from_table(tab, robot, (broken, cable), source, keys=skeys)
    return cable, t_fail2, sp2, how


def case_from_dict(
    data: dict[str, Any], where: str | Source = "<case>", *, base_dir: str | Path = "."
) -> CaseFile:
    r"""Build a :class:`CaseFile` from parsed failure-case TOML (``docs/recovery.md``); every
    problem raises :class:`~jaxcable.errors.ConfigError` naming the key and the fix."""
    source = where if isinstance(where, Source) else Source(str(where), CASE_DOC)
    check_top(data, _TOP, source)
    robot, broken, _ = robot_table(data, source, base_dir, intact_ok=False)
    try:
        check_robot_supported(robot)
    except InputError as err:
        raise source.wrap(err, ("robot",), CASE_KEYMAP) from None

    keys = ("time", "position", "velocity")
    fail = table(data, "failure", keys, source, required=keys)
    t_fail = as_float(fail, "time", source, ("failure",), nonneg=True)
    r_fail = point(fail["position"], source, ("failure", "position"))
    v_fail = point(fail["velocity"], source, ("failure", "velocity"))
    second = _second_failure(data, robot, broken, t_fail, source)
    keymap = dict(CASE_KEYMAP)
    if "safe_pose" in data or second is None or second[1] > t_fail:
        sp_tab = table(data, "safe_pose", SAFE_POSE_KEYS, source)
        sp, sp_source = safe_pose_from_table(sp_tab, robot, broken, source)
        if sp_source != "explicit":
            keymap["sp"] = ("safe_pose", "height")
    else:  # both at once: the first cable's SP is never aimed at
        sp, sp_source = second[2], second[3]
    settings = settings_from_tables(data, source)
    # The dtypes of a study's states (``FailureStates.cases``: the robot's floats, int32
    # cables), so that a case from a file and a study's state run the same compiled program.
    f = robot.anchors.dtype
    extra = {}
    if second is not None:
        cable2, t_fail2, sp2, sp2_source = second
        extra = dict(
            broken2=jnp.asarray(cable2 - 1, jnp.int32),
            t_fail2=jnp.asarray(t_fail2, f),
            sp2=jnp.asarray(sp2, f),
        )
        if sp2_source != "explicit":
            keymap["sp2"] = ("second_failure", "safe_pose", "height")
        sp_source = f"{sp_source}; after the second failure {sp2_source}"
    try:
        case = FailureCase(
            r_fail=jnp.asarray(r_fail, f),
            v_fail=jnp.asarray(v_fail, f),
            t_fail=jnp.asarray(t_fail, f),
            sp=jnp.asarray(sp, f),
            broken=jnp.asarray(broken - 1, jnp.int32),
            **extra,
        )
        check_case(robot, case, settings)
    except InputError as err:
        raise source.wrap(err, (), keymap) from None
    return CaseFile(
        robot=robot,
        case=case,
        settings=settings,
        name=data.get("name", Path(source.path).stem),
        description=data.get("description", ""),
        sp_source=sp_source,
        broken_cable=broken,
        second_cable=0 if second is None else second[0],
        source=source.path,
    )


def load_case(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> CaseFile:
    r"""Load a failure-case file (``docs/recovery.md``) with ``--set`` overrides; returns a
    :class:`CaseFile`. Raises :class:`~jaxcable.errors.ConfigError` before anything runs."""
    data, text = read_toml(path)
    data, source = apply_overrides(data, overrides, str(path), CASE_DOC)
    if overrides:
        text += "\n# --set overrides\n" + "".join(f"# {o}\n" for o in overrides)
    out = case_from_dict(data, source, base_dir=Path(path).parent)
    return dataclasses.replace(out, text=text)
