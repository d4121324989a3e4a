"""Algorithm 1 of the paper (variational EM), one entry point for MDP and POMDP E-steps.

The E-steps live where their policy class does: the analytic soft-Bellman and the
exact-posterior E-steps for Markov policies in :mod:`survival_em.mdp.em`, the parametric
E-step (L-BFGS on the exact −F(φ, θ) and its gradient) for memoryless policies and
finite-state controllers in :mod:`survival_em.pomdp.gradient_em`. This module sits above
both and only dispatches, so that neither package reaches into the other's layer.
"""

from __future__ import annotations

from typing import Literal

from survival_em.core.model import SurvivalModel
from survival_em.mdp.em import EMResult
from survival_em.mdp.em import run_em as _run_mdp_em
from survival_em.pomdp.gradient import GradientEMResult
from survival_em.pomdp.gradient_em import gradient_em

__all__ = ["run_em"]

EStepKind = Literal["soft-bellman", "posterior", "gradient"]


def run_em(model: SurvivalModel, horizon: int, iterations: int = 20, *,
           e_step: EStepKind = "soft-bellman", initial_policy=None, tol: float = 0.0,
           progress: bool | None = None,
           policy_class: str = "memoryless") -> EMResult | GradientEMResult:
    """Run Algorithm 1 for ``iterations`` iterations (or until the policy changes by ≤ ``tol``).

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T.
    iterations : int
        K ≥ 1, the most iterations run.
    e_step : {"soft-bellman", "posterior", "gradient"}
        The analytic E-step for Markov π_Q, the exact posterior (Q unrestricted)
        (:func:`survival_em.mdp.em.run_em`), or the POMDP's parametric E-step
        (:func:`survival_em.pomdp.gradient_em.gradient_em`, which returns a
        :class:`~survival_em.pomdp.gradient_em.GradientEMResult` whose first fields are
        those of :class:`~survival_em.mdp.em.EMResult`).
    initial_policy : Policy or array, optional
        π⁰ (state-based); the uniform policy by default. For ``e_step="gradient"``: the
        logits θ⁰ of ``policy_class``.
    tol : float
        Stop once ``max_policy_change`` ≤ tol.
    progress : bool, optional
        A tqdm progress bar; by default shown only when stderr is a terminal.
    policy_class : str
        For ``e_step="gradient"`` only: ``"memoryless"``, ``"memoryless-time-varying"`` or
        ``"fsc:N"`` (an N-node finite-state controller).
    """
    if e_step == "gradient":
        return gradient_em(model, horizon, iterations, policy_class=policy_class,
                           initial=initial_policy, tol=tol, progress=progress)
    return _run_mdp_em(model, horizon, iterations, e_step=e_step, initial_policy=initial_policy,
                       tol=tol, progress=progress)
