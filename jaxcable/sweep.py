r"""Deprecated: moved to :mod:`jaxcable.maps` (0.2); this module re-exports it for one release.
See ``docs/layout.md`` for what moved where."""

import warnings

from jaxcable.maps import *  # noqa: F403
from jaxcable.maps import __all__  # noqa: F401

warnings.warn(
    "jaxcable.sweep is deprecated; import from jaxcable.maps instead",
    DeprecationWarning,
    stacklevel=2,
)
