r"""The errors jaxcable raises on purpose, in one hierarchy.

Failure is a value, bad input is an error: an infeasible point or an unrecoverable state comes
back as a flag or NaN in the result; a value the caller got wrong raises one of these, before
any work starts, with a message that names the field and says how to fix it.

* :class:`JaxcableError`: the base; ``except JaxcableError`` catches every deliberate error.
* :class:`InputError` (also a ``ValueError``): a value given to the library is invalid
  (``field`` names it: ``"tau_min"``, ``"sp"``, ...).
* :class:`UnknownFieldError` (also a ``TypeError``): a keyword names no field.
* :class:`ConfigError`: a file or an override is invalid; the message starts with the file and
  the key (``sweep.toml: [grid] x: ...``), or with the override (``--set grid.x.num=0: ...``).
* :class:`StoreError` (also a ``RuntimeError``): a store cannot be written or read as asked.
* :class:`PlotError`: a dataset cannot be drawn as asked.

Messages are in library terms (``overwrite=True``, ``sel={...}``); an error may carry a
``cli_fix``, the same fix in the command line's words (``--overwrite``, ``--sel``), which
:func:`JaxcableError.cli_message` uses. The library never mentions flags itself.
"""

from __future__ import annotations

__all__ = [
    "JaxcableError",
    "InputError",
    "UnknownFieldError",
    "ConfigError",
    "StoreError",
    "PlotError",
]


class JaxcableError(Exception):
    r"""Base class of jaxcable's errors.

    Args:
        problem: what is wrong, naming the field (and the file or store, where there is one).
        fix: how to fix it, in library terms (appended after ``"; "``).
        cli_fix: the same fix in the command line's words (default: ``fix``).
        field: the name of the offending field, for callers that re-raise with their own
            context (a file and key).
    """

    def __init__(
        self,
        problem: str,
        *,
        fix: str | None = None,
        cli_fix: str | None = None,
        field: str | None = None,
    ):
        self.problem = problem
        self.fix = fix
        self.cli_fix = cli_fix
        self.field = field
        super().__init__(self._text(fix))

    def _text(self, fix: str | None) -> str:
        return self.problem if not fix else f"{self.problem}; {fix}"

    def cli_message(self) -> str:
        """The message with the command line's wording of the fix."""
        return self._text(self.cli_fix or self.fix)

    def with_context(self, where: str, cls: type[JaxcableError] | None = None) -> JaxcableError:
        """The same error prefixed by ``where`` (a file and key, or an override), as ``cls``
        (default: the same class)."""
        new = (cls or type(self))(
            f"{where}: {self.problem}", fix=self.fix, cli_fix=self.cli_fix, field=self.field
        )
        return new


class InputError(JaxcableError, ValueError):
    """A value given to the library is invalid; ``field`` names it."""


class UnknownFieldError(InputError, TypeError):
    """A keyword names no field of the object (also a ``TypeError``, as Python's own)."""


class ConfigError(InputError):
    """A configuration file or override is invalid; the message names the file (or the
    override), the key and the fix."""


class StoreError(JaxcableError, RuntimeError):
    """A store cannot be written or read as asked (the message says why and what to do)."""


class PlotError(InputError):
    """A dataset cannot be drawn as asked (the message says which selection is needed)."""
