r"""jaxcable: differentiable JAX batch analysis of cable-driven parallel robots after a cable
failure (after "Improving a Cable Robot Recovery Strategy by Actuator Dynamics").

Public API: the robot model (:func:`paper_robot`, :func:`make_robot`, :class:`CableRobot`,
:func:`load_robot`), the kinematics module, the acceleration limits (:func:`accel_limits`,
:class:`Limits`), sweeps (:func:`load_sweep`; :mod:`jaxcable.sweep`, :mod:`jaxcable.store`,
:mod:`jaxcable.plots`) and the recovery rollout (:func:`simulate`, :class:`FailureCase`,
:class:`Settings`, :func:`load_case`). Import never changes JAX's global configuration:
enable float64 yourself (``jax.config.update("jax_enable_x64", True)``) for analysis.
"""

from importlib.metadata import PackageNotFoundError, version

from jaxcable import kinematics
from jaxcable.config import ConfigError, load_case, load_robot, load_sweep
from jaxcable.limits import Limits, accel_limits, limits_kernel
from jaxcable.robot import CableRobot, make_robot, paper_robot
from jaxcable.simulate import FailureCase, Settings, simulate

try:
    __version__ = version("jaxcable")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"

__all__ = [
    "CableRobot",
    "ConfigError",
    "FailureCase",
    "Limits",
    "Settings",
    "__version__",
    "accel_limits",
    "kinematics",
    "limits_kernel",
    "load_case",
    "load_robot",
    "load_sweep",
    "make_robot",
    "paper_robot",
    "simulate",
]
