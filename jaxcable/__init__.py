r"""jaxcable: differentiable JAX batch analysis of cable-driven parallel robots after a cable
failure (after "Improving a Cable Robot Recovery Strategy by Actuator Dynamics").

Public API: the robot model (:func:`paper_robot`, :func:`make_robot`, :class:`CableRobot`,
:func:`load_robot`), the kinematics module, and the acceleration limits
(:func:`accel_limits`, :class:`Limits`). Import never changes JAX's global configuration:
enable float64 yourself (``jax.config.update("jax_enable_x64", True)``) for analysis.
"""

from importlib.metadata import PackageNotFoundError, version

from jaxcable import kinematics
from jaxcable.config import ConfigError, load_robot
from jaxcable.limits import Limits, accel_limits, limits_kernel
from jaxcable.robot import CableRobot, make_robot, paper_robot

try:
    __version__ = version("jaxcable")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"

__all__ = [
    "CableRobot",
    "ConfigError",
    "Limits",
    "__version__",
    "accel_limits",
    "kinematics",
    "limits_kernel",
    "load_robot",
    "make_robot",
    "paper_robot",
]
