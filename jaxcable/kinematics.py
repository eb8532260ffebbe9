r"""Deprecated: moved to :mod:`jaxcable.model.kinematics` (0.2); this module re-exports it for one
release.
See ``docs/layout.md`` for what moved where."""

import warnings

from jaxcable.model.kinematics import *  # noqa: F403

warnings.warn(
    "jaxcable.kinematics is deprecated; import from jaxcable.model.kinematics instead",
    DeprecationWarning,
    stacklevel=2,
)
