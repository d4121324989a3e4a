"""What each verify row compares (its ``method``) and whether it can fail (its ``kind``).

A row is a **comparison** when its residual sets quantities from different code paths (or a
code path and an independent reference: brute-force trajectory sums, Storm, cvxpy, Monte
Carlo, a plain recursion) against each other, so that a wrong input or a broken recursion
makes it fail; ``tests/verify/test_rows_can_fail.py`` feeds each such row a broken input.
A row is an **identity** when, on the model it reads, its two sides are one computation
rearranged (e.g. ``kl_posterior`` telescopes to log Σ P(s₀)β₀ + F for any β, so
log P − (−F) − KL is 0 by construction): it is reported, not counted as a check. A
**finding** reports a measured fact and never fails. Rows whose residual mixes both (an
identity on the model under study, brute force on tiny models) are comparisons, and their
``method`` says which part compares what.
"""

from __future__ import annotations

from survival_em.verify.checks import CheckResult

__all__ = ["ROWS", "label", "count_kinds"]

_BF = "brute-force Σ_τ (verify.oracle)"

#: id → (kind, method).
ROWS: dict[str, tuple[str, str]] = {
    "F1": ("comparison", "paper_grid's sizes vs the counts derived from docs/paper-grid.md"),
    "F2": ("comparison", "forward filter's S(1) vs 1 (f(60) = 1, derived)"),
    "F3": ("comparison", "forward filter's median vs the spec's tested fact 13 (docs/paper-grid.md)"),
    "P1": ("comparison", "VI backup value vs forward-filter T·J_T of the VI policy (mdp.inference)"),
    "P2": ("comparison", "survival-DP value vs forward-filter log S(T) of the DP policy"),
    "P3": ("comparison", "VI value, forward-filter log S(T) of π_VI, survival-DP value"),
    "P4": ("comparison", "backward pass of free_energy vs forward filter of evaluate"),
    "P5": ("identity", "free_energy's kl_posterior telescopes to log Σ P(s₀)β₀ + F: P4 rearranged"),
    "R1": ("comparison", f"evaluate vs {_BF}"),
    "R2": ("comparison", f"state_marginals, posterior_marginals vs {_BF}"),
    "R3": ("comparison", f"free_energy vs {_BF}"),
    "R4": ("identity", "free_energy vs evaluate: R3 and R1 rearranged (kl_posterior telescopes)"),
    "R5": ("comparison", "free_energy's −F (backward) vs evaluate's log S(T) (forward)"),
    "R6": ("identity", "evaluate vs free_energy(π, π): R1 and R3 rearranged"),
    "R7": ("comparison", "VI and survival DP vs enumeration of every deterministic policy"),
    "S1": ("comparison", "survival DP vs Storm's Pmin[F≤T dead] (stormpy)"),
    "C1": ("comparison", f"tiny models: free_energy's −F and KL vs {_BF}; model under study: "
                         "identity (kl_posterior telescopes)"),
    "C2": ("comparison", "−F (backward) vs log S(T) (forward filter), tiny models and the model"),
    "C3": ("comparison", "−F at π_Q vs −F at 30 random perturbations per tiny model"),
    "C4": ("comparison", f"tiny models: EM history vs {_BF}; the model under study: the E-step's "
                         "T·J_T vs a seeded Monte Carlo mean of Σ log p (its 1e-6 CI); "
                         "the EM history's −F = T·J_T itself is an identity"),
    "C5": ("comparison", "the E-step's value vs free_energy's −F after the M-step, per iteration"),
    "C6": ("comparison", "analytic soft-Bellman E-step vs cvxpy's convex program vs free_energy"),
    "C7": ("comparison", "EM's T·J_T vs value iteration's max (the rate bound); the identity (★) "
                         "by free_energy vs the E-step's value on the model and tiny models"),
    "C8": ("identity", "EM history: log P − T·J_T vs kl_to_posterior, which telescopes to it"),
    "C9": ("finding", "survival DP vs forward filter of π_VI (tiny, model, hand-built example)"),
    "C10": ("comparison", "posterior EM's log S(T) per iteration vs the survival DP's max"),
    "C11": ("finding", "soft-Bellman EM's log S(T) sequence on the hand-built counterexample"),
    "C13": ("finding", "rl_objective_reach's support recursion and VI's −inf on the model and a "
                       "hand-built example; survival DP vs forward filter of π_VI"),
    "C12": ("comparison", "VI on the converted survival model vs a plain backward recursion on R"),
    "D1": ("comparison", "γ-discounted VI (mdp.planning) policy: forward-filter log S(T) vs the "
                         "survival DP's max; its value vs mdp.discounted.discounted_value"),
    "G1": ("comparison", "the sufficient condition of proofs/G1 vs survival DP and VI on seeded "
                         "random models"),
    "Q1": ("comparison", "exact ∂(−F)/∂φ vs 3-point finite differences of the exact −F"),
    "Q2": ("identity", "gradient EM history: −F(θ, θ) and T·J_T(θ) are one sum (the KL term is 0)"),
    "Q3": ("comparison", "gradient EM's −F per iteration (certified steps only)"),
    "Q4": ("comparison", "EM's level vs the enumerated / belief optimum"),
    "Q5": ("comparison", "levels found vs belief optimum vs MDP optimum (different solvers)"),
    "Q6": ("comparison", "belief-space planners vs MDP planners on a small grid"),
    "Q7": ("comparison", "belief VI and belief survival DP vs MDP VI and survival DP (o = s)"),
    "Q8": ("comparison", "enumerated controllers vs belief planner vs MDP planner (tiger)"),
    "Q9": ("comparison", "the optimum's policy graph: alpha planner (or point-based backups) vs "
                         "forward pass over (node, state) vs fsc_evaluate"),
    "Q10": ("comparison", "gradient EM's exact level vs the alpha optimum / bounds (different solvers)"),
    "Q11": ("comparison", "the reward-optimal graph's log P (forward pass) vs the survival optimum, "
                          "and back"),
}
for _i in range(1, 6):
    ROWS[f"X{_i}"] = ("comparison", "S(t): forward filter (mdp.inference.evaluate); S(T), battery "
                      "at death, counts: absorbing lifetime chain (rl.lifetime); Ŝ(t): seeded "
                      "Monte Carlo (rl.simulate) in its DKW band")


def label(result: CheckResult) -> CheckResult:
    """``result`` with its ``kind`` and ``method`` from :data:`ROWS` (findings stay findings)."""
    kind, method = ROWS.get(result.id, ("comparison", result.method))
    if result.finding:
        kind = "finding"
    return result._replace(kind=kind, method=method if result.method is None else result.method)


def count_kinds(results) -> dict[str, int]:
    """How many rows of each kind."""
    out = {"comparison": 0, "identity": 0, "finding": 0}
    for r in results:
        out[r.kind] = out.get(r.kind, 0) + 1
    return out
