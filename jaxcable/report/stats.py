"""The report layer's name for :mod:`jaxcable.stats` (the intervals moved below the design
layer, which needs them for its paired choices): the same functions, re-exported."""

from jaxcable.stats import *  # noqa: F403
from jaxcable.stats import __all__  # noqa: F401
