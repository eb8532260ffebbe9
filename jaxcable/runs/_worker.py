r"""The JAX settings of a Dask worker, applied when the worker starts (a worker plugin), before
it unpickles any jaxcable object: module-level constants built before ``jax_enable_x64`` would
be float32, and the worker's results would differ from the client's in the last bits. The
client's persistent compilation cache goes with them: a worker loads the programs the client
(or another worker) compiled instead of compiling each itself (~45 s per rollout program here),
unless the worker has a cache folder of its own or cannot write the client's.

This module imports only JAX and Dask (``jaxcable.runs`` loads its submodules lazily), so
that unpickling the plugin imports nothing of jaxcable's before the settings are in."""

from __future__ import annotations

import os

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["CACHE_SETTINGS", "JaxSettings", "apply"]

#: The compilation cache's settings: taken only by a worker without a cache folder of its own.
CACHE_SETTINGS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")


def _writable(folder: str) -> bool:
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def apply(settings: dict) -> None:
    """Apply the client's JAX ``settings`` (config name -> value) in this process. The cache
    settings only where this process has no cache folder yet and can write the client's (on a
    cluster without a shared file system the folder is the worker's own, at the same path)."""
    import jax

    own_cache = bool(jax.config.jax_compilation_cache_dir)
    folder = settings.get("jax_compilation_cache_dir")
    take_cache = not own_cache and bool(folder) and _writable(folder)
    for name, value in settings.items():
        if value is None or (name in CACHE_SETTINGS and not take_cache):
            continue
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)


class JaxSettings(WorkerPlugin):
    """Apply ``settings`` (JAX config name -> value) on every worker, also those started later
    (a worker restarted after a crash)."""

    name = "jaxcable-jax-settings"

    def __init__(self, settings: dict):
        self.settings = dict(settings)

    def setup(self, worker):
        apply(self.settings)
