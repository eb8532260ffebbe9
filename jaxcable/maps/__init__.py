r"""Acceleration-limit maps: sweeps of the limits over dense grids of positions, directions and
parameters (the paper's Figs. 5-7).

* :mod:`~jaxcable.maps.spec`: :class:`SweepSpec`, what a sweep evaluates (checked on build);
* :mod:`~jaxcable.maps.engine`: the chunk layout and the jitted, sharded chunk kernel;
* :mod:`~jaxcable.maps.dataset`: the labelled :class:`xarray.Dataset` layout of the results.

Third layer: imports :mod:`jaxcable.limits` and :mod:`jaxcable.model`, never the recovery.
"""

from jaxcable.chunks import Plan
from jaxcable.maps.dataset import dataset_from_arrays
from jaxcable.maps.engine import AT_TARGET, compute, iter_chunks, plan
from jaxcable.maps.spec import (
    DEFAULT_CHUNK_ITEMS,
    PARAM_UNITS,
    Axis,
    SweepSpec,
    fibonacci_sphere,
    line_directions,
)

__all__ = [
    "AT_TARGET",
    "Axis",
    "DEFAULT_CHUNK_ITEMS",
    "PARAM_UNITS",
    "Plan",
    "SweepSpec",
    "compute",
    "dataset_from_arrays",
    "fibonacci_sphere",
    "iter_chunks",
    "line_directions",
    "plan",
]
