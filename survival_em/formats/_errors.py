"""The error every reader of :mod:`survival_em.formats` raises for a bad file or bad options."""

from __future__ import annotations

from survival_em.core.errors import ModelFileError

__all__ = ["FormatError"]


class FormatError(ModelFileError):
    """A model file that its reader cannot turn into a survival model (syntax, meaning, rounding).

    The message names the file, the line or entry and the value, as every ``ModelError`` does;
    the command lines turn it into exit status 2.
    """
