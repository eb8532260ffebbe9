r"""Deprecated: moved to :mod:`jaxcable.io.store` (0.2); this module re-exports it for one
release. See ``docs/layout.md`` for what moved where."""

import warnings

from jaxcable.errors import StoreError  # noqa: F401
from jaxcable.io.store import *  # noqa: F403
from jaxcable.maps.dataset import dataset_from_arrays  # noqa: F401
from jaxcable.recovery.dataset import summary_dict, trajectory_dataset  # noqa: F401

warnings.warn(
    "jaxcable.store is deprecated; import from jaxcable.io.store instead",
    DeprecationWarning,
    stacklevel=2,
)
