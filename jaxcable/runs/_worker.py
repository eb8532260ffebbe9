r"""The JAX settings of a Dask worker, applied when the worker starts (a worker plugin), before
it unpickles any jaxcable object: module-level constants built before ``jax_enable_x64`` would
be float32, and the worker's results would differ from the client's in the last bits.

This module imports only JAX and Dask (``jaxcable.runs`` loads its submodules lazily), so
that unpickling the plugin imports nothing of jaxcable's before the settings are in."""

from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["JaxSettings"]


class JaxSettings(WorkerPlugin):
    """Apply ``settings`` (JAX config name -> value) on every worker, also those started later
    (a worker restarted after a crash)."""

    name = "jaxcable-jax-settings"

    def __init__(self, settings: dict):
        self.settings = dict(settings)

    def setup(self, worker):
        import jax

        for name, value in self.settings.items():
            if value is not None and getattr(jax.config, name) != value:
                jax.config.update(name, value)
