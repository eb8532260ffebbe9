r"""Checks of a failure case against its robot, before a rollout (the rollout itself never
raises on values: it is traced, and a bad state is a flag in its summary)."""

from __future__ import annotations

import numpy as np

from jaxcable.errors import InputError
from jaxcable.limits.workspace import static_equilibrium
from jaxcable.model.robot import CableRobot, check_in_frame, check_two_broken
from jaxcable.recovery.types import FailureCase, Settings

__all__ = ["check_robot_supported", "check_case", "SUPPORTED_CABLES"]

#: The robots the recovery strategy simulates: point masses with 4 to 8 cables, one of them
#: broken (two, at once or one after the other, with 5 or more: ``FailureCase.broken2``).
#: With 4 (the paper's kind) every stage is the paper's; with 5-8 the tensions and the
#: connecting-path LP are those of :mod:`jaxcable.recovery.redundant` (exact for any number of
#: live cables), and the iterative connecting path (written for 3 live cables) is refused.
SUPPORTED_CABLES = (4, 5, 6, 7, 8)


def check_robot_supported(robot: CableRobot, settings: Settings | None = None) -> None:
    r"""Raise :class:`~jaxcable.errors.InputError` (naming the field) if the recovery cannot
    simulate this robot: it needs 4 to 8 cables (3 to 7 live after one breaks), motors with
    positive inertia (the plant integrates the motor dynamics of eq. 5) and, with more than 4
    cables, the LP connecting path (``settings.connect``)."""
    m = robot.n_cables
    if m not in SUPPORTED_CABLES:
        raise InputError(
            f"anchors: the recovery strategy supports robots with 4 to 8 cables (one breaks); "
            f"this robot has {m}",
            fix="use a robot with 4 to 8 cables (the acceleration limits and maps support any "
            "number)",
            field="anchors",
        )
    if settings is not None and m > 4 and settings.connect != "lp":
        raise InputError(
            f"connecting: the iterative connecting path (section 3.1.2) is written for 3 live "
            f"cables; this robot has {m - 1} after the failure",
            fix='use connecting = "lp" (exact for any number of live cables)',
            field="connecting",
        )
    if np.any(np.asarray(robot.jm) <= 0):
        raise InputError(
            "jm: the simulation needs a positive motor inertia, got "
            f"{np.asarray(robot.jm).tolist()}",
            field="jm",
        )


def check_case(robot: CableRobot, case: FailureCase, settings: Settings | None = None) -> None:
    r"""Check one concrete failure case against its robot; raise
    :class:`~jaxcable.errors.InputError` naming the field (``broken``, ``r_fail``, ``sp``,
    ``t_fail``, ``duration``) and the fix. The safe pose must be inside the frame and in the
    residual static workspace (tensions within ``[tau_min, tau_max]`` hold it there with the
    broken cable at zero)."""
    check_robot_supported(robot, settings)
    broken = _cable_index(case.broken, robot.n_cables, "broken")
    second = case.broken2 is not None and np.asarray(case.broken2).tolist() != -1
    at_once = second and (
        case.t_fail2 is None or float(np.asarray(case.t_fail2)) == float(np.asarray(case.t_fail))
    )
    if second:  # the live set first: it decides which SP can hold
        _check_second(robot, case, settings)
    check_in_frame(robot, case.r_fail, "r_fail", "the failure position")
    check_in_frame(robot, case.sp, "sp", "the safe pose")
    # Both at once: ``sp`` is the pair's SP (checked with the pair); one cable more may not
    # hold it (each live cable pulls at least tau_min).
    if not at_once and not bool(static_equilibrium(robot, np.asarray(case.sp), int(broken))):
        raise InputError(
            f"sp: {np.round(np.asarray(case.sp), 4).tolist()} is not in the residual static "
            f"workspace with cable {int(broken) + 1} broken (no tensions within "
            "[tau_min, tau_max] hold the end effector there)",
            fix="choose a safe pose inside it",
            field="sp",
        )
    if settings is not None and not settings.duration > float(case.t_fail):
        raise InputError(
            f"duration: the simulation ({settings.duration:g} s) must last longer than the "
            f"failure time ({float(case.t_fail):g} s)",
            field="duration",
        )


def _cable_index(value, m: int, field: str) -> np.ndarray:
    """``value`` as a checked 0-based cable index of an ``m``-cable robot (``field`` names it)."""
    b = np.asarray(value)
    if b.shape != () or not np.issubdtype(b.dtype, np.integer) or not 0 <= b < m:
        raise InputError(
            f"{field}: expected a 0-based cable index in [0, {m - 1}], got {b.tolist()}",
            field=field,
        )
    return b


def _check_second(robot: CableRobot, case: FailureCase, settings: Settings | None) -> None:
    """The second failure of ``case`` (``broken2``, ``t_fail2``, ``sp2``): a cable other than
    the first, at least 3 live after both, the final SP held by the live ones, in the run."""
    m = robot.n_cables
    b2 = _cable_index(case.broken2, m, "broken2")
    if int(b2) == int(case.broken):
        raise InputError(
            f"broken2: the second broken cable must differ from the first ({int(b2) + 1})",
            field="broken2",
        )
    check_two_broken(m, "broken2")
    sp, field = (case.sp, "sp") if case.sp2 is None else (case.sp2, "sp2")
    check_in_frame(robot, sp, field, "the safe pose")
    pair = np.isin(np.arange(m), [int(case.broken), int(b2)])
    if not bool(static_equilibrium(robot, np.asarray(sp), pair)):
        raise InputError(
            f"{field}: {np.round(np.asarray(sp), 4).tolist()} is not in the residual static "
            f"workspace with cables {int(case.broken) + 1} and {int(b2) + 1} broken",
            fix="choose a safe pose inside it",
            field=field,
        )
    t2 = float(case.t_fail if case.t_fail2 is None else case.t_fail2)
    if settings is not None and not settings.duration > t2 + settings.detection_delay:
        raise InputError(
            f"duration: the simulation ({settings.duration:g} s) must last longer than the "
            f"second failure's detection ({t2:g} s + {settings.detection_delay:g} s)",
            field="duration",
        )
