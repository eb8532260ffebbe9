r"""Checks of a failure case against its robot, before a rollout (the rollout itself never
raises on values: it is traced, and a bad state is a flag in its summary)."""

from __future__ import annotations

import numpy as np

from jaxcable.errors import InputError
from jaxcable.limits.workspace import static_equilibrium
from jaxcable.model.robot import CableRobot, check_in_frame
from jaxcable.recovery.types import FailureCase, Settings

__all__ = ["check_robot_supported", "check_case", "SUPPORTED_CABLES"]

#: The recovery strategy (the connecting path of eq. 18 and section 3.1.2, the tension
#: distribution, the sensing) is written for the paper's robot kind: a point mass with 4 cables,
#: 3 of them live after one breaks.
SUPPORTED_CABLES = 4


def check_robot_supported(robot: CableRobot) -> None:
    r"""Raise :class:`~jaxcable.errors.InputError` (naming the field) if the recovery cannot
    simulate this robot: it needs 4 cables (3 live after the failure) and motors with positive
    inertia (the plant integrates the motor dynamics of eq. 5)."""
    m = robot.n_cables
    if m != SUPPORTED_CABLES:
        raise InputError(
            f"anchors: the recovery strategy supports robots with {SUPPORTED_CABLES} cables "
            f"(3 live after one breaks, as in the paper); this robot has {m}",
            fix="use a 4-cable robot (the acceleration limits and maps support any number)",
            field="anchors",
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
    check_robot_supported(robot)
    m = robot.n_cables
    broken = np.asarray(case.broken)
    if broken.shape != () or not np.issubdtype(broken.dtype, np.integer) or not 0 <= broken < m:
        raise InputError(
            f"broken: expected a 0-based cable index in [0, {m - 1}], got {broken.tolist()}",
            field="broken",
        )
    check_in_frame(robot, case.r_fail, "r_fail", "the failure position")
    check_in_frame(robot, case.sp, "sp", "the safe pose")
    if not bool(static_equilibrium(robot, np.asarray(case.sp), int(broken))):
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
