r"""jaxcable: differentiable JAX batch analysis of cable-driven parallel robots after a cable
failure (after "Improving a Cable Robot Recovery Strategy by Actuator Dynamics").

The package reads as the pipeline, one layer per subpackage, imports running one way only
(``tests/test_layers.py`` enforces it):

``errors`` / ``parallel`` / ``chunks`` -> :mod:`~jaxcable.model` (robot, kinematics) ->
:mod:`~jaxcable.limits` (acceleration limits, residual workspace) -> :mod:`~jaxcable.maps`
(sweeps) | :mod:`~jaxcable.recovery` (connecting path, planner, plant, rollout) ->
:mod:`~jaxcable.io` (files in, stores out) -> :mod:`~jaxcable.report` (plots, paper
comparisons, figures) -> :mod:`jaxcable.cli`.

Public API (this namespace, loaded on first use): the robot model (:func:`paper_robot`,
:func:`make_robot`, :class:`CableRobot`, :func:`load_robot`, :mod:`kinematics`), the
acceleration limits (:func:`accel_limits`, :func:`limits_kernel`, :class:`Limits`), sweeps
(:func:`load_sweep`, :class:`SweepSpec`), the recovery (:func:`simulate`,
:func:`simulate_batch`, :class:`FailureCase`, :class:`Settings`, :func:`load_case`), failure
studies (:func:`load_study`, :class:`StudySpec`) and the errors (:class:`JaxcableError` and
its subclasses).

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

import importlib
import sys


def _cli_startup() -> None:
    """Started as the command line (``jaxcable ...`` or ``python -m jaxcable.cli``): Ctrl-C or
    SIGTERM before the command line installs its own handlers (while Python imports and
    compiles it) ends the same way as later, with exit 130 and one line. Only then: importing
    the library changes no global state."""
    import os
    import signal

    def stop(signum, frame):
        os.write(2, b"\njaxcable: interrupted; nothing was written\n")
        os._exit(130)

    signal.signal(signal.SIGINT, stop)
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, stop)


# While ``python -m`` locates a module, ``sys.argv[0]`` is "-m" (Python's documented
# behaviour); the console script's is the ``jaxcable`` executable.
if sys.argv[:1] == ["-m"] or sys.argv[0].rsplit("/", 1)[-1] in ("jaxcable", "jaxcable.exe"):
    _cli_startup()

# After the start-up handler: importing the version reads package metadata (slow enough for a
# Ctrl-C to land in it).
from jaxcable._version import __version__ as __version__  # noqa: E402

# The public names and where they live. Loaded on first use (PEP 562): ``import jaxcable``
# does not import JAX, so that the command line can install its signal handlers and configure
# JAX (float64, the compilation cache, host devices) before JAX starts.
_PUBLIC = {
    "CableRobot": "jaxcable.model",
    "make_robot": "jaxcable.model",
    "paper_robot": "jaxcable.model",
    "kinematics": "jaxcable.model",
    "Limits": "jaxcable.limits",
    "accel_limits": "jaxcable.limits",
    "limits_kernel": "jaxcable.limits",
    "SweepSpec": "jaxcable.maps.spec",
    "FailureCase": "jaxcable.recovery",
    "Phase": "jaxcable.recovery",
    "Settings": "jaxcable.recovery",
    "simulate": "jaxcable.recovery",
    "simulate_batch": "jaxcable.recovery",
    "StudySpec": "jaxcable.studies",
    "CaseFile": "jaxcable.io",
    "StudyFile": "jaxcable.io",
    "SweepFile": "jaxcable.io",
    "load_case": "jaxcable.io",
    "load_robot": "jaxcable.io",
    "load_study": "jaxcable.io",
    "load_sweep": "jaxcable.io",
    "ConfigError": "jaxcable.errors",
    "InputError": "jaxcable.errors",
    "JaxcableError": "jaxcable.errors",
    "PlotError": "jaxcable.errors",
    "StoreError": "jaxcable.errors",
    "UnknownFieldError": "jaxcable.errors",
}

__all__ = sorted([*_PUBLIC, "__version__"])


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxcable' has no attribute {name!r}")


def __dir__():
    return __all__
