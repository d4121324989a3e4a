"""Errors raised where data enters survival_em.

Every error is a ``ValueError`` subclass whose message names the argument in
backticks, the offending index and its value, e.g.
"`transitions[1, 3]` sums to 0.97, not 1".
"""

from __future__ import annotations

__all__ = ["ModelError", "ModelFileError", "PolicyError", "HorizonError"]


class ModelError(ValueError):
    """A survival model's arrays are malformed (shape, NaN, not stochastic, ...)."""


class ModelFileError(ModelError):
    """A saved model file is missing, truncated, corrupt or of an unknown format."""


class PolicyError(ValueError):
    """A policy does not fit its model (shape, not a distribution, wrong horizon)."""


class HorizonError(ValueError):
    """A horizon, discount or tolerance argument is out of range."""
