r"""Deprecated: moved to :mod:`jaxcable.io` (0.2); this module re-exports it for one release.
See ``docs/layout.md`` for what moved where."""

import warnings

from jaxcable.errors import ConfigError  # noqa: F401
from jaxcable.io.case_file import case_from_dict, load_case  # noqa: F401
from jaxcable.io.robot_file import ACTUATOR_KEYS, ROBOT_KEYS, load_robot, robot_from_dict  # noqa: F401
from jaxcable.io.sweep_file import load_sweep, sweep_from_dict  # noqa: F401
from jaxcable.io.toml import apply_overrides, read_toml  # noqa: F401

warnings.warn(
    "jaxcable.config is deprecated; import from jaxcable.io instead",
    DeprecationWarning,
    stacklevel=2,
)
