"""The errors every reader of :mod:`survival_em.formats` raises for a bad file or bad options."""

from __future__ import annotations

from survival_em.core.errors import ModelFileError
from survival_em.core.resources import MemoryLimitError

__all__ = ["FormatError", "FileTooLargeError"]


class FormatError(ModelFileError):
    """A model file that its reader cannot turn into a survival model (syntax, meaning, rounding).

    The message names the file, the line or entry and the value, as every ``ModelError`` does;
    the command lines turn it into exit status 2.
    """


class FileTooLargeError(FormatError, MemoryLimitError):
    """A model whose declared sizes or entries need more memory than the budget, refused before
    anything of that size is allocated: a :class:`FormatError` (the input is refused) and a
    :class:`~survival_em.core.resources.MemoryLimitError` (as a run too large for the machine)."""
