r"""Deprecated: moved to :mod:`jaxcable.report.plots` (0.2); this module re-exports it for one
release.
See ``docs/layout.md`` for what moved where."""

import warnings

from jaxcable.errors import PlotError  # noqa: F401
from jaxcable.report.plots import *  # noqa: F403

warnings.warn(
    "jaxcable.plots is deprecated; import from jaxcable.report.plots instead",
    DeprecationWarning,
    stacklevel=2,
)
