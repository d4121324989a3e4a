"""Numerical checks run by ``python -m survival_em.verify``.

Each check computes a residual, compares it with a stated tolerance and says
whether it passed; a *finding* (such as the gap of claim C9) is reported with
its numbers and never fails. A check is a pure function of precomputed
results, so the expensive passes over a large model run once.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import uniform_policy
from survival_em.mdp.inference import Evaluation, backward_messages, evaluate, free_energy
from survival_em.mdp.planning import SurvivalDP, ValueIteration, survival_dp, value_iteration
from survival_em.verify.extended import difference, relative
from survival_em.verify.oracle import best_deterministic, brute_force
from survival_em.worlds.random_models import random_model, random_policy

__all__ = ["CheckResult", "ModelRun", "run_model", "model_checks", "random_model_checks"]


class CheckResult(NamedTuple):
    """One row of the verification table.

    id: short identifier (``F1``, ``P2``, ``R1``, …).
    statement: what is checked, in a few words.
    residual: the measured violation (0 is perfect; for a finding, its size).
    tolerance: the largest residual that passes.
    passed: residual ≤ tolerance (always True for a finding).
    finding: True when the row reports a fact rather than tests a claim.
    detail: extra numbers (JSON-serialisable); the experiment rows put the numbers the
        paper's sentence rests on in ``detail["values"]`` and its verdict in
        ``detail["verdict"]``.
    kind: ``"comparison"`` (the residual compares quantities from different code paths, or a
        code path with an independent reference: a wrong input can make it fail),
        ``"identity"`` (the two sides are one computation rearranged on the model the row
        reads: the row cannot fail there, it is reported, not counted as a check), or
        ``"finding"`` (a measured fact; never fails). Set by :func:`label`.
    method: which code paths the row compares (``ROWS`` in :mod:`survival_em.verify.rows`).
    about: which model the row is about: the model under study (its name), ``"tiny random
        models"`` (the library's self-checks), ``"built-in worlds"``, or a combination; empty
        when the row's producer did not say (the command line fills it in).
    """

    id: str
    statement: str
    residual: float
    tolerance: float
    passed: bool
    finding: bool = False
    detail: dict | None = None
    kind: str = "comparison"
    method: str | None = None
    about: str = ""


def _check(id_, statement, residual, tolerance, detail=None) -> CheckResult:
    residual = float(residual)
    return CheckResult(id_, statement, residual, float(tolerance),
                       bool(residual <= tolerance), False, detail)


class ModelRun(NamedTuple):
    """The exact results on one model that the model checks read."""

    model: SurvivalModel
    horizon: int
    uniform: Evaluation
    vi: ValueIteration
    vi_eval: Evaluation
    dp: SurvivalDP
    dp_eval: Evaluation
    #: log βₜ of the uniform policy (T+1, S): the backward pass that P4, P5 and C1 read (as the
    #: prior's side of free_energy, set against the forward filter); None: computed there.
    uniform_log_beta: np.ndarray | None = None


def run_model(model: SurvivalModel, horizon: int) -> ModelRun:
    """Evaluate the uniform policy, value iteration and the survival DP once, and the uniform
    policy's backward messages."""
    vi = value_iteration(model, horizon)
    dp = survival_dp(model, horizon)
    uniform = uniform_policy(model)
    return ModelRun(model, horizon, evaluate(model, uniform, horizon), vi,
                    evaluate(model, vi.policy, horizon), dp, evaluate(model, dp.policy, horizon),
                    backward_messages(model, uniform, horizon))


def _rel(a: float, b: float) -> float:
    """|a − b| / max(1, |b|) in the extended reals (−inf = −inf: 0; never NaN)."""
    return relative(a, b)


def model_checks(run: ModelRun, rtol: float = 1e-10) -> list[CheckResult]:
    """Checks of the planners and recursions on one (possibly large) model."""
    model, horizon = run.model, run.horizon
    out = [
        _check("P1", "VI value = exact T·J_T of the VI policy",
               _rel(run.vi_eval.expected_log_reward, run.vi.value), rtol),
        _check("P2", "survival-DP value = exact log P(Ā_T) of its policy",
               _rel(run.dp_eval.log_survival, run.dp.log_survival), rtol),
    ]
    jensen = difference(run.vi_eval.log_survival, run.vi.value)
    dp_gap = difference(run.dp.log_survival, run.vi_eval.log_survival)
    out.append(_check(
        "P3", "max T·J_T ≤ log P(Ā_T|π_VI) ≤ max log P(Ā_T)",
        max(0.0, -jensen, -dp_gap), rtol * max(1.0, abs(run.dp.log_survival)),
        {"max_expected_log_reward": run.vi.value, "log_survival_vi": run.vi_eval.log_survival,
         "log_survival_dp": run.dp.log_survival, "gap_nats": dp_gap,
         "survival_ratio_dp_over_vi": float(np.exp(dp_gap))},
    ))
    fe = free_energy(model, uniform_policy(model), uniform_policy(model), horizon,
                     log_beta=run.uniform_log_beta)
    out.append(_check("P4", "backward log Σ P(s₀)β₀ = forward log S(T) (uniform π)",
                      _rel(fe.log_survival, run.uniform.log_survival), rtol))
    # +inf = +inf when sure death is reachable: T·J_T = −inf and P_π charges dead trajectories
    gap = difference(run.uniform.log_survival, run.uniform.expected_log_reward)
    out.append(_check("P5", "log P(Ā_T) − T·J_T = KL(P_π‖posterior) ≥ 0 (uniform π)",
                      max(relative(fe.kl_posterior, gap), -fe.kl_posterior),
                      rtol, {"jensen_gap": gap, "kl_posterior": fe.kl_posterior}))
    return out


def random_model_checks(seeds, *, horizon: int = 3, atol: float = 1e-10) -> list[CheckResult]:
    """Recursions and planners against the brute-force oracle on tiny seeded models."""
    worst = {"evaluate": 0.0, "marginals": 0.0, "free_energy": 0.0, "planners": 0.0,
             "decomposition": 0.0, "bound": 0.0, "jensen": 0.0}
    seeds = list(seeds)
    for seed in seeds:
        rng = np.random.default_rng(seed)
        observed = seed % 2 == 0
        model = random_model(rng, 3, 2, None if observed else 2,
                             survival_per_action=seed % 3 == 0)
        pol = random_policy(rng, model, horizon, over="state" if observed else "observation")
        q = random_policy(rng, model, horizon)
        bf = brute_force(model, pol, horizon, q_policy=q)
        ev = evaluate(model, pol, horizon)
        fe = free_energy(model, q, pol, horizon)
        from survival_em.mdp.inference import posterior_marginals, state_marginals

        worst["evaluate"] = max(worst["evaluate"], abs(ev.log_survival - bf.log_survival),
                                abs(ev.expected_log_reward - bf.expected_log_reward))
        worst["marginals"] = max(
            worst["marginals"],
            float(np.max(np.abs(state_marginals(model, pol, horizon) - bf.state_marginals))),
            float(np.max(np.abs(posterior_marginals(model, pol, horizon)
                                - bf.posterior_marginals))))
        worst["free_energy"] = max(worst["free_energy"],
                                   abs(fe.neg_free_energy - bf.neg_free_energy),
                                   abs(fe.kl_prior - bf.kl_prior),
                                   abs(fe.kl_posterior - bf.kl_posterior))
        worst["decomposition"] = max(worst["decomposition"],
                                     abs(fe.neg_free_energy + fe.kl_posterior - ev.log_survival))
        worst["bound"] = max(worst["bound"], fe.neg_free_energy - ev.log_survival)
        fe_self = free_energy(model, pol, pol, horizon)
        worst["jensen"] = max(worst["jensen"], abs(ev.log_survival - ev.expected_log_reward
                                                   - fe_self.kl_posterior),
                              -fe_self.kl_posterior)
        if observed:
            best = best_deterministic(model, horizon)
            worst["planners"] = max(
                worst["planners"],
                abs(value_iteration(model, horizon).value - best.expected_log_reward),
                abs(survival_dp(model, horizon).log_survival - best.log_survival))
    n = len(seeds)
    return [
        _check("R1", f"evaluate = Σ_τ (log P(Ā_T), T·J_T), {n} random models",
               worst["evaluate"], atol),
        _check("R2", "state and posterior marginals = Σ_τ", worst["marginals"], atol),
        _check("R3", "−F, KL(Q‖P_π), KL(Q‖posterior) = Σ_τ", worst["free_energy"], atol),
        _check("R4", "log P(Ā_T) = −F + KL(Q‖posterior)", worst["decomposition"], atol),
        _check("R5", "−F ≤ log P(Ā_T)", max(0.0, worst["bound"]), atol),
        _check("R6", "log P − T·J_T = KL(P_π‖posterior) ≥ 0", worst["jensen"], atol),
        _check("R7", "VI, survival DP = best deterministic policy (brute force)",
               worst["planners"], atol),
    ]
