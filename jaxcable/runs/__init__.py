r"""The run layer: chunked results run into their stores, here, on a Dask cluster or as the
shards of a job array (:mod:`jaxcable.runs.engine`), with one progress protocol
(:mod:`jaxcable.runs.progress`). Above :mod:`jaxcable.io` (which only reads and writes); the
only layer that starts processes.

Submodules load on first use, so that a Dask worker can import the worker plugin
(:mod:`jaxcable.runs._worker`) before anything that builds JAX constants."""

import importlib

_PUBLIC = {
    "run_chunks": "jaxcable.runs.engine",
    "DaskTarget": "jaxcable.runs.engine",
    "parse_shard": "jaxcable.runs.engine",
    "run_sweep": "jaxcable.runs.results",
    "run_study": "jaxcable.runs.results",
    "keep_trajectories": "jaxcable.runs.results",
    "StudyChunks": "jaxcable.runs.results",
    "SweepChunks": "jaxcable.runs.results",
    "Progress": "jaxcable.runs.progress",
    "TqdmProgress": "jaxcable.runs.progress",
    "NullProgress": "jaxcable.runs.progress",
    "CallbackProgress": "jaxcable.runs.progress",
}

__all__ = list(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxcable.runs' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
