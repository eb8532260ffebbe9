r"""The edge of the library: files in, stores out.

* :mod:`~jaxcable.io.toml`: TOML values and tables, ``--set`` overrides, and where an error
  comes from (:class:`~jaxcable.io.toml.Source`);
* :mod:`~jaxcable.io.robot_file`, :mod:`~jaxcable.io.sweep_file`,
  :mod:`~jaxcable.io.case_file`: robot, sweep and failure-case files into typed objects
  (:class:`~jaxcable.io.sweep_file.SweepFile`, :class:`~jaxcable.io.case_file.CaseFile`);
* :mod:`~jaxcable.io.store`: chunked, resumable Zarr stores (read and written here; run
  chunk by chunk by :mod:`jaxcable.runs`).

Nothing below this layer reads a file. Imports the engine layers; never the report or the CLI.
"""

from jaxcable.io.case_file import CaseFile, case_from_dict, load_case
from jaxcable.io.robot_file import load_robot, robot_from_dict
from jaxcable.io.store import (
    StoreReport,
    SweepReport,
    open_study,
    open_sweep,
    write_dataset,
)
from jaxcable.io.study_file import StudyFile, load_study, study_from_dict
from jaxcable.io.sweep_file import SweepFile, load_sweep, sweep_from_dict
from jaxcable.io.toml import apply_overrides

__all__ = [
    "CaseFile",
    "StoreReport",
    "StudyFile",
    "load_study",
    "open_study",
    "study_from_dict",
    "write_dataset",
    "SweepFile",
    "SweepReport",
    "apply_overrides",
    "case_from_dict",
    "load_case",
    "load_robot",
    "load_sweep",
    "open_sweep",
    "robot_from_dict",
    "sweep_from_dict",
]
