r"""jaxcable: differentiable JAX batch analysis of cable-driven parallel robots after a cable
failure (after "Improving a Cable Robot Recovery Strategy by Actuator Dynamics").

The package reads as the pipeline, one layer per subpackage, imports running one way only
(``tests/test_layers.py`` enforces it):

``errors`` / ``parallel`` / ``chunks`` -> :mod:`~jaxcable.model` (robot, kinematics) ->
:mod:`~jaxcable.limits` (acceleration limits, residual workspace) -> :mod:`~jaxcable.maps`
(sweeps) | :mod:`~jaxcable.recovery` (connecting path, planner, plant, rollout) ->
:mod:`~jaxcable.io` (files in, stores out) -> :mod:`~jaxcable.report` (plots, paper
comparisons, figures) -> :mod:`jaxcable.cli`.

Public API (this namespace): the robot model (:func:`paper_robot`, :func:`make_robot`,
:class:`CableRobot`, :func:`load_robot`, :mod:`kinematics`), the acceleration limits
(:func:`accel_limits`, :func:`limits_kernel`, :class:`Limits`), sweeps (:func:`load_sweep`,
:class:`SweepSpec`), the recovery (:func:`simulate`, :class:`FailureCase`, :class:`Settings`,
:func:`load_case`) and the errors (:class:`JaxcableError` and its subclasses).

**Jit policy.** Every computing function of this namespace is jitted itself
(:func:`accel_limits`, :func:`limits_kernel`, :func:`simulate`): call it directly; calling it
inside your own ``jax.jit``, ``jax.vmap`` or ``jax.grad`` is fine (a nested jit is inlined).
Static configuration (method names, sizes, the static fields of :class:`Settings`) is part of
the compilation key; floats are traced, so a new value of a float never recompiles. The
lower-level functions of the subpackages (kernels, plant, planner, connecting path) are plain
traceable functions: their caller jits them. The command line follows the same rule: it calls
the public entry points and never wraps them in ``jax.jit`` itself.

Import never changes JAX's global configuration: enable float64 yourself
(``jax.config.update("jax_enable_x64", True)``) for analysis; the library also runs in float32.
"""

from jaxcable._version import __version__
from jaxcable.errors import (
    ConfigError,
    InputError,
    JaxcableError,
    PlotError,
    StoreError,
    UnknownFieldError,
)
from jaxcable.io.case_file import CaseFile, load_case
from jaxcable.io.robot_file import load_robot
from jaxcable.io.sweep_file import SweepFile, load_sweep
from jaxcable.limits import Limits, accel_limits, limits_kernel
from jaxcable.maps.spec import SweepSpec
from jaxcable.model import CableRobot, kinematics, make_robot, paper_robot
from jaxcable.recovery import FailureCase, Phase, Settings, simulate

__all__ = [
    "CableRobot",
    "CaseFile",
    "ConfigError",
    "FailureCase",
    "InputError",
    "JaxcableError",
    "Limits",
    "Phase",
    "PlotError",
    "Settings",
    "StoreError",
    "SweepFile",
    "SweepSpec",
    "UnknownFieldError",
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
