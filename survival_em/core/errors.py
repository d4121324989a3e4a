"""Errors raised where data enters survival_em.

Every error is a ``ValueError`` subclass whose message names the argument in
backticks, the offending index and its value, e.g.
"`transitions[1, 3]` sums to 0.97, not 1".
"""

from __future__ import annotations

__all__ = ["ModelError", "ModelFileError", "ObservabilityError", "PolicyError", "HorizonError",
           "require_fully_observed"]


class ModelError(ValueError):
    """A survival model's arrays are malformed (shape, NaN, not stochastic, ...)."""


class ModelFileError(ModelError):
    """A saved model file is missing, truncated, corrupt or of an unknown format."""


class PolicyError(ValueError):
    """A policy does not fit its model (shape, not a distribution, wrong horizon)."""


class HorizonError(ValueError):
    """A horizon, discount or tolerance argument is out of range."""


class ObservabilityError(ModelError):
    """An MDP solver was given a model with observations (a POMDP)."""


#: What to call instead, by the MDP function refused.
_POMDP_ALTERNATIVES = (
    "survival_em.pomdp.belief_planning.belief_survival_dp / belief_value_iteration (the exact "
    "history-dependent optimum), survival_em.run_em(model, T, e_step='gradient') (memoryless "
    "or finite-state controllers), survival_em.pomdp.belief_planning.belief_em (Algorithm 1 "
    "on beliefs)")


def require_fully_observed(model, function: str) -> None:
    """Raise :class:`ObservabilityError` when ``model`` has observations.

    ``function`` names the refused call in the message, which names the POMDP functions and
    the explicit way to plan on the hidden state (``model.fully_observed()``).
    """
    if not model.is_fully_observed:
        raise ObservabilityError(
            f"`model` is a POMDP (O = {model.n_observations} observations): {function} plans on "
            f"the hidden state, which its agent does not see. For the POMDP use "
            f"{_POMDP_ALTERNATIVES}; to plan on the hidden state on purpose (the fully observed "
            f"upper bound), pass model.fully_observed()")
