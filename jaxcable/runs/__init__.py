r"""The run layer: chunked results run into their stores, here, on a Dask cluster or as the
shards of a job array (:mod:`jaxcable.runs.engine`), with one progress protocol
(:mod:`jaxcable.runs.progress`). Above :mod:`jaxcable.io` (which only reads and writes); the
only layer that starts processes."""

from jaxcable.runs.engine import DaskTarget, parse_shard, run_chunks
from jaxcable.runs.progress import CallbackProgress, NullProgress, Progress, TqdmProgress
from jaxcable.runs.results import StudyChunks, SweepChunks, keep_trajectories, run_study, run_sweep

__all__ = [
    "run_chunks",
    "run_sweep",
    "run_study",
    "keep_trajectories",
    "DaskTarget",
    "parse_shard",
    "StudyChunks",
    "SweepChunks",
    "Progress",
    "TqdmProgress",
    "NullProgress",
    "CallbackProgress",
]
