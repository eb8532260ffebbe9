r"""The robot model: the :class:`CableRobot` PyTree (paper section 2, Table 1), its kinematics
(eqs. 1-7, 12-17, direct kinematics) and the small-vector helpers the kernels are written with.

First layer of the pipeline: it imports nothing else from jaxcable but :mod:`jaxcable.errors`.
"""

from jaxcable.model import kinematics, vectors
from jaxcable.model.robot import (
    PAPER_DEFAULTS,
    PER_CABLE_FIELDS,
    CableRobot,
    make_robot,
    motor_speed,
    paper_robot,
    speed_torque_bounds,
    torque_bounds,
    validate_robot,
)

__all__ = [
    "CableRobot",
    "PAPER_DEFAULTS",
    "PER_CABLE_FIELDS",
    "kinematics",
    "make_robot",
    "motor_speed",
    "paper_robot",
    "speed_torque_bounds",
    "torque_bounds",
    "validate_robot",
    "vectors",
]
