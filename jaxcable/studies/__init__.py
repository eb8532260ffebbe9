r"""Failure studies: the recovery rolled out for many failure states at once.

* :mod:`~jaxcable.studies.states`: the failure states (quasi-random, random or grid; over a
  box or the nominal workspace);
* :mod:`~jaxcable.studies.spec`: :class:`StudySpec`, what a study evaluates (checked on build);
* :mod:`~jaxcable.studies.engine`: the chunked, sharded batch rollout and the labelled layout.

Fourth layer: imports the recovery, the limits and the model; never the maps, the files or the
report.
"""

from jaxcable.studies.engine import FORMAT, METRICS, compute, iter_study_chunks, study_layout
from jaxcable.studies.spec import DEFAULT_CHUNK_STATES, PARAM_UNITS, StudySpec
from jaxcable.studies.states import (
    FailureStates,
    Interval,
    Levels,
    StateSampling,
    in_nominal_workspace,
    quasi_random,
)

__all__ = [
    "DEFAULT_CHUNK_STATES",
    "FORMAT",
    "FailureStates",
    "Interval",
    "Levels",
    "METRICS",
    "PARAM_UNITS",
    "StateSampling",
    "StudySpec",
    "compute",
    "in_nominal_workspace",
    "iter_study_chunks",
    "quasi_random",
    "study_layout",
]
