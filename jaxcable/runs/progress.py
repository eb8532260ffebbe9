r"""Progress of long runs: one protocol (:class:`Progress`), injected into the run layer, as
diffrax injects its progress meter; the kernels never see it.

:class:`TqdmProgress` draws a bar on stderr (items per second, time left), :class:`NullProgress`
says nothing, :class:`CallbackProgress` calls a function with ``(done, total)`` after every
chunk (notebooks, GUIs, logs). :func:`as_progress` turns the ``progress=`` argument of the run
functions (``True``, ``False``, a callable or a :class:`Progress`) into one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

__all__ = ["Progress", "TqdmProgress", "NullProgress", "CallbackProgress", "as_progress"]


@runtime_checkable
class Progress(Protocol):
    r"""What a run reports: ``start`` once (``total`` items, ``initial`` already done, the
    ``unit`` and a ``desc``ription), ``update(n)`` after each chunk (``n`` items), ``close``
    at the end (also after an error or an interrupt)."""

    def start(self, total: int, initial: int, unit: str, desc: str) -> None: ...

    def update(self, n: int) -> None: ...

    def close(self) -> None: ...


class NullProgress:
    """Reports nothing."""

    def start(self, total, initial, unit, desc):
        pass

    def update(self, n):
        pass

    def close(self):
        pass


class TqdmProgress:
    """A tqdm bar on stderr: items per second and the time left."""

    def __init__(self):
        self._bar = None

    def start(self, total, initial, unit, desc):
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=total,
            initial=initial,
            unit=unit,
            unit_scale=True,
            desc=desc,
            smoothing=0.1,
            disable=initial >= total,
        )

    def update(self, n):
        if self._bar is not None:
            self._bar.update(n)

    def close(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class CallbackProgress:
    """Calls ``fn(done, total)`` after every chunk (and once at the start)."""

    def __init__(self, fn: Callable[[int, int], object]):
        self.fn, self.done, self.total = fn, 0, 0

    def start(self, total, initial, unit, desc):
        self.total, self.done = total, initial
        self.fn(self.done, self.total)

    def update(self, n):
        self.done += n
        self.fn(self.done, self.total)

    def close(self):
        pass


def as_progress(progress) -> Progress:
    r"""``True``: a :class:`TqdmProgress`; ``False``/``None``: :class:`NullProgress`; a
    :class:`Progress`: itself; a callable ``fn(done, total)``: :class:`CallbackProgress`."""
    if progress is True:
        return TqdmProgress()
    if progress is False or progress is None:
        return NullProgress()
    if isinstance(progress, Progress):
        return progress
    if callable(progress):
        return CallbackProgress(progress)
    raise TypeError(f"progress: expected a bool, a Progress or a callable, got {progress!r}")
