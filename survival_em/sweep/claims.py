"""The claims of the ledger on one model, as rows of a sweep.

``verify`` checks each claim on the model under study plus a few tiny models and reports
the worst residual; a sweep asks the same question of each model separately, so each claim
here is a function of one model's runs (:class:`ModelRuns`) that returns one row:

* ``verdict``: ``pass`` / ``fail`` for a claim the paper asserts (residual ≤ tolerance or
  not), ``finding`` / ``pass`` for a measured fact (C9, C11), ``error`` when the task raised;
* ``residual``: how far what the claim asserts is from holding (0 is perfect), in the units
  of ``verify`` (nats, relative to max(1, |·|) where ``verify`` scales);
* ``value``: the quantity the sweep's summary and figure are about.

The definitions, with K = ``iterations``, π⁰ the uniform policy and π^{k+1} the policy
after iteration k of soft-Bellman EM (:func:`~survival_em.mdp.em.run_em`; EM may stop
before K once the policy stops changing, then k runs over the iterations it ran):

* **C11**: L_k = log P(Ā_T | π^k), k = 0 … K (π⁰ included). ``value`` = ``residual`` =
  max(0, max_k (L_k − L_{k+1})), the largest one-iteration drop, in nats (0 when log P never
  drops). ``verdict`` = ``finding`` when value > 1e-12 (the ledger's tolerance of C11),
  else ``pass``.
* **C9**: ``value`` = max_π log P(Ā_T | π) − log P(Ā_T | π_VI) (survival DP minus the value
  of the value-iteration policy), in nats. ``residual`` = the violation of the chain
  max T·J_T ≤ log P(Ā_T | π_VI) ≤ max log P(Ā_T | π), each side relative to max(1, |·|),
  0 when it holds. ``verdict`` = ``fail`` when residual > 1e-10, else ``finding`` when
  value > 1e-10, else ``pass`` (π_VI also maximises survival).
* **C1**/**C2** (π_Q, π two policies of ``random_policy(default_rng(seed))``):
  C1 residual = |log P(Ā_T|π) − (−F(Q,P_π)) − KL(Q‖P(·|Ā_T,π))|, value = KL(Q‖posterior);
  C2 residual = max(0, −F − log P), value = log P − (−F) (the bound's slack).
* **C4**: residual = value = max_k |−F_k − T·J_T(π^{k+1})| / max(1, |T·J_T|).
* **C5**: the chain e_k ≤ −F_k ≤ e_{k+1} (e_k the E-step's optimum); residual = value = its
  largest relative drop, 0 when none.
* **C7**: gap_k = max T·J_T − T·J_T(π^k) ≤ T log A / k; residual = max(0, max_k(gap_k −
  bound_k)); value = the final gap.
* **C8**: residual = max_k |(log P − T·J_T) − KL(P_π‖posterior)| / max(1, |gap|) (and −KL
  when negative); value = the final KL, in nats.
* **C10** (posterior EM from π⁰): log P(Ā_T|π^k) non-decreasing and ≤ the survival DP;
  residual = the largest relative violation; value = DP − the final log P, in nats.

The other ledger ids (C3, C6, C12, the POMDP claims Q1–Q8) are not per-model checks (a
cvxpy solve, perturbation searches, model-free identities): :func:`check_model_claims`
refuses them with :class:`ClaimSelectionError`, listing :data:`SUPPORTED_CLAIMS`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import uniform_policy
from survival_em.mdp.em import EMResult, run_em
from survival_em.mdp.inference import Evaluation, evaluate, free_energy
from survival_em.mdp.planning import SurvivalDP, ValueIteration, survival_dp, value_iteration
from survival_em.verify.claims import CLAIMS
from survival_em.worlds.random_models import random_policy

__all__ = ["SUPPORTED_CLAIMS", "ClaimSelectionError", "ClaimRow", "ModelRuns", "model_runs",
           "check_model_claims", "parse_claims"]

#: The claim ids a sweep checks per model, in the order of the ledger.
SUPPORTED_CLAIMS = ("C1", "C2", "C4", "C5", "C7", "C8", "C9", "C10", "C11")


class ClaimSelectionError(ValueError):
    """A claim id the sweep does not check per model."""


class ClaimRow(NamedTuple):
    """One claim on one model: verdict, residual, value (module docstring), message."""

    claim: str
    verdict: str
    residual: float
    value: float
    message: str = ""


class ModelRuns(NamedTuple):
    """The exact runs on one model that the claims read (a run not needed is None)."""

    model: SurvivalModel
    horizon: int
    seed: int
    uniform: Evaluation
    vi: ValueIteration
    vi_eval: Evaluation
    dp: SurvivalDP
    soft: EMResult | None
    posterior: EMResult | None


def parse_claims(text) -> tuple[str, ...]:
    """``"C9,C11"`` (or a sequence of ids) → ids in the ledger's order; refuse the others."""
    ids = [c.strip() for c in (text.split(",") if isinstance(text, str) else text)]
    if not ids or any(not c for c in ids):
        raise ClaimSelectionError(f"`claims` is {text!r}: expected ids such as C9,C11")
    for i, c in enumerate(ids):
        if c not in SUPPORTED_CLAIMS:
            known = "a ledger claim that is not a per-model check" if c in CLAIMS else "not a claim id"
            raise ClaimSelectionError(
                f"`claims[{i}]` is {c!r}: {known}; a sweep supports {', '.join(SUPPORTED_CLAIMS)}")
    return tuple(c for c in SUPPORTED_CLAIMS if c in set(ids))


def model_runs(model: SurvivalModel, horizon: int, iterations: int, seed: int,
               claims=SUPPORTED_CLAIMS) -> ModelRuns:
    """Planners, evaluations and the EM variants the ``claims`` need, on one model.

    The ledger's claims C4–C11 are about the MDP: a model with observations is checked on its
    hidden-state MDP (:meth:`~survival_em.core.model.SurvivalModel.fully_observed`), on purpose.
    """
    model = model.fully_observed()
    vi = value_iteration(model, horizon)
    soft = (run_em(model, horizon, iterations, progress=False)
            if {"C4", "C5", "C7", "C8", "C11"} & set(claims) else None)
    post = (run_em(model, horizon, iterations, e_step="posterior", progress=False)
            if "C10" in claims else None)
    return ModelRuns(model, horizon, seed, evaluate(model, uniform_policy(model), horizon), vi,
                     evaluate(model, vi.policy, horizon), survival_dp(model, horizon), soft, post)


def _history(result: EMResult, field: str) -> np.ndarray:
    return np.array([getattr(r, field) for r in result.history])


def _asserted(cid: str, residual: float, value: float) -> ClaimRow:
    tol = CLAIMS[cid].tolerance
    return ClaimRow(cid, "pass" if residual <= tol else "fail", float(residual), float(value))


def _c1_c2(runs: ModelRuns) -> tuple[ClaimRow, ClaimRow]:
    rng = np.random.default_rng(runs.seed)
    m, h = runs.model, runs.horizon
    q, p = random_policy(rng, m, h), random_policy(rng, m, h)
    fe = free_energy(m, q, p, h)
    log_p = evaluate(m, p, h).log_survival  # the forward filter, not free_energy's backward pass
    c1 = abs(log_p - fe.neg_free_energy - fe.kl_posterior)
    return (_asserted("C1", c1, fe.kl_posterior),
            _asserted("C2", max(0.0, fe.neg_free_energy - log_p), log_p - fe.neg_free_energy))


def _c4(runs: ModelRuns) -> ClaimRow:
    neg_f, jt = _history(runs.soft, "neg_free_energy"), _history(runs.soft, "expected_log_reward")
    r = float(np.max(np.abs(neg_f - jt) / np.maximum(1.0, np.abs(jt))))
    return _asserted("C4", r, r)


def _c5(runs: ModelRuns) -> ClaimRow:
    neg_f, e_val = _history(runs.soft, "neg_free_energy"), _history(runs.soft, "e_step_value")
    chain = np.empty(2 * len(neg_f))
    chain[0::2], chain[1::2] = e_val, neg_f
    r = max(0.0, float(np.max((chain[:-1] - chain[1:]) / np.maximum(1.0, np.abs(chain[1:])))))
    return _asserted("C5", r, r)


def _c7(runs: ModelRuns) -> ClaimRow:
    jt = _history(runs.soft, "expected_log_reward")
    k = np.arange(1, len(jt) + 1)
    gaps = runs.vi.value - jt
    bound = runs.horizon * np.log(runs.model.n_actions) / k
    return _asserted("C7", max(0.0, float(np.max(gaps - bound))), float(gaps[-1]))


def _c8(runs: ModelRuns) -> ClaimRow:
    gap = _history(runs.soft, "log_survival") - _history(runs.soft, "expected_log_reward")
    kl = _history(runs.soft, "kl_to_posterior")
    r = max(float(np.max(np.abs(gap - kl) / np.maximum(1.0, np.abs(gap)))), float(np.max(-kl)))
    return _asserted("C8", r, float(kl[-1]))


def _c9(runs: ModelRuns) -> ClaimRow:
    tol = CLAIMS["C9"].tolerance
    log_vi, best = runs.vi_eval.log_survival, runs.dp.log_survival
    gap = best - log_vi
    low = (runs.vi.value - log_vi) / max(1.0, abs(log_vi))  # max T·J_T ≤ log P(π_VI)
    high = (log_vi - best) / max(1.0, abs(best))  # log P(π_VI) ≤ max log P
    residual = max(0.0, low, high)
    verdict = "fail" if residual > tol else ("finding" if gap > tol else "pass")
    return ClaimRow("C9", verdict, residual, float(gap))


def _c10(runs: ModelRuns) -> ClaimRow:
    seq = np.concatenate([[runs.uniform.log_survival], _history(runs.posterior, "log_survival")])
    scale = np.maximum(1.0, np.abs(seq))
    r = max(0.0, float(np.max((seq[:-1] - seq[1:]) / scale[1:])),
            float(np.max((seq - runs.dp.log_survival) / scale)))
    return _asserted("C10", r, runs.dp.log_survival - float(seq[-1]))


def _c11(runs: ModelRuns) -> ClaimRow:
    seq = np.concatenate([[runs.uniform.log_survival], _history(runs.soft, "log_survival")])
    drop = max(0.0, float(np.max(seq[:-1] - seq[1:])))
    return ClaimRow("C11", "finding" if drop > CLAIMS["C11"].tolerance else "pass", drop, drop)


def check_model_claims(runs: ModelRuns, claims=SUPPORTED_CLAIMS) -> list[ClaimRow]:
    """One :class:`ClaimRow` per claim id (ledger order), as the module docstring defines."""
    claims = parse_claims(claims)
    out: list[ClaimRow] = []
    if "C1" in claims or "C2" in claims:
        out += [r for r in _c1_c2(runs) if r.claim in claims]
    table = {"C4": _c4, "C5": _c5, "C7": _c7, "C8": _c8, "C9": _c9, "C10": _c10, "C11": _c11}
    out += [table[c](runs) for c in claims if c in table]
    return out
