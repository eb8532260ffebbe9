r"""XLA compile options of the rollout programs (per program, not process-wide).

The recovery rollout and the programs built on it (a study's batch, the sharded batch, the
tuning and sensitivity derivatives) are large unrolled elementwise graphs: the 4-cable
``simulate`` is ~18,000 jaxpr equations, and its compilation, not its run, is most of the time
of a small study, a tuning start or the test suite. XLA:CPU compiles them about a third
faster with its classic loop emitters than with its newer MLIR fusion emitters
(``xla_cpu_use_fusion_emitters=False``), at the same or a better run speed. The public
``accel_limits`` is compiled with them too: its large batches run in tiles
(:func:`jaxcable.batching.tiled_vmap`), and a tiled loop compiled with the fusion emitters ran
slower than no tiles (2.4 M against 3.6 M pairs/s, 3 live cables), with the classic emitters
2-3x faster. The sweep and map kernels keep XLA's defaults: there the option saved a fraction
of a second of compilation, and its effect on their run time was within the machine's noise
(0.93x in one comparison, 1.27x slower in another).

Measured with ``benchmarks/compile_flags.py`` (a fresh process per variant and round,
alternating; 2-core x86_64, jax 0.10.2, float64, 2026-12-22): see BENCHMARKS.md. Results agree
to rounding, not bitwise (relative 2e-15 on the paper case's trajectory, 1e-11 on a batch).

The options go to ``jax.jit(..., compiler_options=...)`` of the package's own jits of those
programs when they are called at the top level. JAX refuses the options on a nested jit, so
called with traced arguments (inside a caller's ``jax.jit``, ``jax.grad`` or ``jax.vmap``)
the same function is a plain ``jax.jit``, inlined into the caller's program and compiled with
the caller's options. XLA refuses an option it does not know, so they are only set for the
jaxlib versions they were measured on (:data:`MEASURED`); elsewhere the programs compile with XLA's
defaults.

**Kept programs.** A program made with ``jit_rollout(..., keep=NAME)`` may be kept traced (on
disk, by the run layer: :mod:`jaxcable.runs.programs`) so that a later process skips its trace:
while a keeper is installed (:func:`keeping_programs`), its top-level calls go through the
keeper, which runs the kept program of the call's arguments (their shapes, dtypes, tree and
static arguments, and ``NAME``) or traces, keeps and runs it. ``NAME`` (a tuple of JSON-able
values) must hold everything the trace depends on besides the arguments and the package's
source: the values a closure captures (the tuner's objective kind and weights, say). Calls
inside a caller's transform, and every call while no keeper is installed (the library's
default), are the plain jitted call. This module only calls the keeper; it writes nothing.
"""

from __future__ import annotations

import contextlib
import functools
from importlib import metadata

import jax

#: The jaxlib versions ``(major, minor)``, inclusive, on which the options were measured.
MEASURED = ((0, 10), (0, 10))


def _jaxlib_version() -> tuple[int, int] | None:
    try:
        major, minor = metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (metadata.PackageNotFoundError, ValueError):
        return None


def rollout_options(version: tuple[int, int] | None = None) -> dict:
    """The compile options of the rollout programs for jaxlib ``version`` (default: the
    installed one); empty outside :data:`MEASURED`."""
    version = _jaxlib_version() if version is None else version
    if version is None or not MEASURED[0] <= version <= MEASURED[1]:
        return {}
    return {"xla_cpu_use_fusion_emitters": False}


#: The options every rollout program of the package is compiled with (this jaxlib).
ROLLOUT_OPTIONS = rollout_options()


def traced(*trees) -> bool:
    """Whether any leaf of ``trees`` is a tracer (the call is inside a caller's transform)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


#: The keeper of traced programs of this process (:func:`keeping_programs`), or None.
_KEEPER = None


@contextlib.contextmanager
def keeping_programs(keeper):
    r"""Within the block, top-level calls of the programs made with ``jit_rollout(...,
    keep=NAME)`` go through ``keeper`` (None: none do), an object with ``call(program, args,
    kwargs)`` that returns what ``program.tuned(*args, **kwargs)`` returns (see the module
    docstring; :class:`jaxcable.runs.programs.ProgramStore` is one), and top-level batch
    rollouts through its ``simulate_batch``, if it has one (:func:`current_keeper`). The
    keeper of the block before is restored on the way out."""
    before = install_keeper(keeper)
    try:
        yield keeper
    finally:
        install_keeper(before)


def install_keeper(keeper):
    """Install ``keeper`` for the rest of the process, or until the next install (None: no
    keeper), as :func:`keeping_programs` does for a block: for an interactive session, where
    no block holds the session. Returns the keeper it replaces."""
    global _KEEPER
    before, _KEEPER = _KEEPER, keeper
    return before


def current_keeper():
    """The keeper installed by :func:`keeping_programs` (None outside one): the batch rollout
    (:func:`jaxcable.recovery.rollout.simulate_batch`) runs through its ``simulate_batch``
    where it has one."""
    return _KEEPER


class _RolloutJit:
    """A jitted function compiled with :data:`ROLLOUT_OPTIONS` when called at the top level,
    and as a plain ``jax.jit`` (inlined into the caller's program) when called with traced
    arguments: JAX refuses ``compiler_options`` on a nested jit. With ``keep`` (a name), a
    top-level call goes through the installed keeper, if any (:func:`keeping_programs`)."""

    def __init__(self, fun, kwargs, keep=None):
        self.fun = fun
        self.keep = None if keep is None else tuple(keep)
        names = kwargs.get("static_argnames", ())
        self.static_argnames = (names,) if isinstance(names, str) else tuple(names)
        if "static_argnums" in kwargs and keep is not None:
            raise TypeError("jit_rollout: keep= takes static arguments by name only")
        self._plain = jax.jit(fun, **kwargs)
        self._tuned = (
            jax.jit(fun, compiler_options=dict(ROLLOUT_OPTIONS), **kwargs)
            if ROLLOUT_OPTIONS
            else self._plain
        )
        functools.update_wrapper(self, fun)

    @property
    def tuned(self):
        """The top-level jitted call (with the options), never through a keeper."""
        return self._tuned

    def __call__(self, *args, **kwargs):
        if traced(args, kwargs):
            return self._plain(*args, **kwargs)
        if self.keep is not None and _KEEPER is not None:
            return _KEEPER.call(self, args, kwargs)
        return self._tuned(*args, **kwargs)

    def lower(self, *args, **kwargs):
        """``jax.jit(...).lower`` of the top-level program (with the options)."""
        return self._tuned.lower(*args, **kwargs)

    def _cache_size(self) -> int:
        """Compiled programs in memory, both variants."""
        n = self._plain._cache_size()
        return n if self._tuned is self._plain else n + self._tuned._cache_size()


def jit_rollout(fun=None, /, *, keep=None, **kwargs):
    """``jax.jit`` with :data:`ROLLOUT_OPTIONS` at the top level (usable as
    ``@jit_rollout`` or ``partial(jit_rollout, static_argnames=...)``); see
    :class:`_RolloutJit`. ``keep``: the program's name for a keeper (module docstring)."""
    if fun is None:
        return functools.partial(jit_rollout, keep=keep, **kwargs)
    return _RolloutJit(fun, kwargs, keep)
