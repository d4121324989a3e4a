"""The claims ledger: each claim of the paper (and of the issue) with its check.

Every claim has an id, a statement, the paper's place, a derivation in
``proofs/`` and a check that computes a residual against a stated tolerance.
Claims the paper asserts fail the verifier when their residual exceeds the
tolerance; *findings* (C9, C11) are measured and reported, never failed.

The checks read precomputed runs (:class:`MainRun` on the model under study,
:class:`TinyRun` on seeded tiny models), so no expensive pass runs twice.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import markov_policy, uniform_policy
from survival_em.mdp.death import DegenerateObjectiveWarning
from survival_em.mdp.em import EMResult, run_em, soft_bellman_e_step
from survival_em.mdp.inference import evaluate, free_energy
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.verify.checks import CheckResult, ModelRun
from survival_em.verify.extended import difference, relative, scaled
from survival_em.verify.independent import (
    check_d1,
    check_g1,
    mc_excess_extended,
    monte_carlo_log_reward,
    star_residual,
)
from survival_em.verify.oracle import brute_force
from survival_em.verify.timing import Timings
from survival_em.worlds.random_models import random_model, random_policy

__all__ = ["Claim", "CLAIMS", "MainRun", "TinyRun", "main_run", "tiny_runs", "check_claims"]


class Claim(NamedTuple):
    """id, statement, paper location, proof file, tolerance, and whether it is a finding."""

    id: str
    statement: str
    paper: str
    proof: str
    tolerance: float
    finding: bool = False


CLAIMS: dict[str, Claim] = {c.id: c for c in [
    Claim("C1", "log P(Ā_T|π) = −F(Q,P_π) + KL(Q‖P(·|Ā_T,π))", "§II-B eq:log_fe",
          "proofs/C1_decomposition.md", 1e-10),
    Claim("C2", "−F(Q,P_π) ≤ log P(Ā_T|π)", "§II-B after eq:log_fe",
          "proofs/C2_lower_bound.md", 1e-10),
    Claim("C3", "M-step: −F(Q_{π_Q},P_π) is maximised at π = π_Q", "§II-B Algorithm 1 l.3",
          "proofs/C3_m_step.md", 1e-12),
    Claim("C4", "after the M-step −F = T·J_T(π^{k+1})", "§II-B last display",
          "proofs/C4_bound_equals_rl_objective.md", 1e-10),
    Claim("C5", "−F after the M-step is non-decreasing in k", "§II-B monotone chain",
          "proofs/C5_monotone_bound.md", 1e-10),
    Claim("C6", "soft-Bellman π_Q maximises −F over Markov π_Q (cvxpy, perturbations)",
          "§II-B Rawlik et al.", "proofs/C6_soft_bellman.md", 1e-6),
    Claim("C7", "soft-Bellman EM → max T·J_T; gap_k ≤ KL(P_π*‖P_π⁰)/k", "(issue; proximal point)",
          "proofs/C7_convergence_rate.md", 1e-10),
    Claim("C8", "log P(Ā_T|π) − T·J_T(π) = KL(P_π‖P(·|Ā_T,π)) ≥ 0", "(Jensen gap)",
          "proofs/C8_jensen_gap.md", 1e-10),
    Claim("C9", "max T·J_T ≤ log P(Ā_T|π_VI) ≤ max log P(Ā_T|π): the gap", "l. 207, l. 271",
          "proofs/C9_objective_gap.md", 1e-10, finding=True),
    Claim("C10", "posterior EM: log P(Ā_T|π^k) ↑ and ≤ survival DP", "(Toussaint & Storkey)",
          "proofs/C10_posterior_em.md", 1e-10),
    Claim("C11", "does soft-Bellman EM increase log P(Ā_T|π^k) monotonically?", "§II-B; errata E4",
          "proofs/C11_survival_not_monotone.md", 1e-12, finding=True),
    Claim("C12", "a reward MDP R is a survival problem with p = exp(R − max R)",
          "not in the paper (the converse of §II-C)",
          "proofs/C12_reward_to_survival.md", 1e-10),
    Claim("C13", "sure death in reach: T·J_T = −inf for every policy, log P(Ā_T|π) still ranks",
          "not in the paper (§II-B's r = log P(A=1|s) when P(A=1|s) = 0)",
          "proofs/C13_sure_death.md", 1e-10, finding=True),
    Claim("D1", "the γ = 0.95 VI policy (the agent's objective) vs the survival-DP optimum",
          "§III Agent Settings (γ = 0.95); errata E4", "proofs/C9_objective_gap.md", 1e-10),
    Claim("G1", "a sufficient condition for max T·J_T's policy to be survival-optimal", "(issue)",
          "proofs/G1_zero_gap_condition.md", 1e-10),
    # The POMDP claims (rows of survival_em.verify.pomdp_checks, with their own statements there).
    Claim("Q1", "the exact ∂(−F)/∂φ equals finite differences", "§II-B algo2_1 (gradient methods)",
          "proofs/Q1_exact_gradient.md", 1e-8),
    Claim("Q2", "parametric C4: after θ^{k+1} = φ^k, −F = T·J_T(θ^{k+1})", "§II-B algo2_2",
          "proofs/Q2_parametric_bound_equals_objective.md", 1e-10),
    Claim("Q3", "parametric C5: −F non-decreasing when no inner ascent ends below its start",
          "§II-B monotone chain", "proofs/Q3_parametric_monotone.md", 1e-10),
    Claim("Q4", "aliased rooms: a stochastic memoryless policy beats every deterministic one",
          "(Singh, Jaakkola & Jordan 1994)", "proofs/Q4_stochastic_beats_deterministic.md", 1e-10),
    Claim("Q5", "policy classes: every level found ≤ belief optimum ≤ MDP; det. memoryless ≤ det. N-node",
          "(issue)",
          "proofs/Q5_policy_class_ordering.md", 1e-10),
    Claim("Q6", "paper grid: reachable beliefs are point masses, belief optima = MDP optima",
          "§III (the battery classes)", "proofs/Q6_grid_point_mass_beliefs.md", 1e-10),
    Claim("Q7", "belief space: Algorithm 1 with history-dependent Q; o = s gives the MDP optima",
          "§II-B Algorithm 1", "proofs/Q7_belief_space_algorithm1.md", 1e-10),
    Claim("Q8", "tiger: det. memoryless < det. 2-node < belief < MDP, both objectives", "(issue)",
          "proofs/Q8_tiger_memory_matters.md", 0.0),
    Claim("Q9", "the alpha vectors' optimal policy graph attains the optimum (forward pass, FSC)",
          "not in the paper (§II-B's POMDP case, exact)", "proofs/Q9_alpha_vectors.md", 1e-10),
    Claim("Q10", "the fraction of the history-dependent optimum gradient EM reaches (≤ 1)", "(issue)",
          "proofs/Q9_alpha_vectors.md", 1e-10),
    Claim("Q11", "POMDP objective mismatch: log P of the T·J_T-optimal policy ≤ max log P, and back",
          "l. 207 (POMDP case)", "proofs/Q9_alpha_vectors.md", 1e-10),
]}


class MainRun(NamedTuple):
    """EM on the model under study, with the planners' results (a variant not run is None)."""

    base: ModelRun
    soft: EMResult | None
    posterior: EMResult | None
    soft_initial_log_survival: float


class TinyRun(NamedTuple):
    """EM and the oracle on one seeded tiny model."""

    seed: int
    model: SurvivalModel
    horizon: int
    soft: EMResult
    posterior: EMResult


def main_run(base: ModelRun, iterations: int, variants=("soft-bellman", "posterior"),
             progress: bool | None = None, timings: Timings | None = None) -> MainRun:
    """Run the EM variants on ``base.model`` for ``iterations`` iterations."""
    model, horizon = base.model, base.horizon
    timings = Timings() if timings is None else timings
    with warnings.catch_warnings():
        # sure death in reach under every policy: the C13 row reports it (with the states)
        warnings.simplefilter("ignore", DegenerateObjectiveWarning)
        runs = {v: timings.shared(f"EM on the model: {v}, {iterations} iterations", run_em, model,
                                  horizon, iterations, e_step=v, progress=progress)
                for v in variants}
    return MainRun(base, runs.get("soft-bellman"), runs.get("posterior"),
                   base.uniform.log_survival)


#: The EM variant of the main model each claim reads (claims not listed read none).
NEEDS = {"C1": "soft-bellman", "C4": "soft-bellman", "C5": "soft-bellman",
         "C7": "soft-bellman", "C8": "soft-bellman", "C10": "posterior", "C11": "soft-bellman"}


def tiny_runs(seeds, horizon: int = 3, iterations: int = 12) -> list[TinyRun]:
    """Seeded tiny MDPs (S = 3, A = 2), both EM variants."""
    out = []
    for seed in seeds:
        model = random_model(seed, 3, 2, survival_per_action=seed % 3 == 0,
                             sparse=seed % 4 == 1)
        out.append(TinyRun(seed, model, horizon, run_em(model, horizon, iterations, progress=False),
                           run_em(model, horizon, iterations, e_step="posterior", progress=False)))
    return out


def _result(claim_id: str, residual: float, detail: dict | None = None,
            statement: str | None = None) -> CheckResult:
    claim = CLAIMS[claim_id]
    residual = float(residual)
    passed = True if claim.finding else bool(residual <= claim.tolerance)
    return CheckResult(claim.id, statement or claim.statement, residual, claim.tolerance,
                       passed, claim.finding, detail)


def _history(result: EMResult, field: str) -> np.ndarray:
    return np.array([getattr(r, field) for r in result.history])


# -- one function per claim ------------------------------------------------------------

def check_c1_c2(main: MainRun, tiny: list[TinyRun]) -> list[CheckResult]:
    worst_eq, worst_le = 0.0, 0.0
    pairs = []
    model, horizon = main.base.model, main.base.horizon
    # The model under study: the uniform prior's backward pass from run_model (P4, P5 read it).
    pairs.append((model, main.soft.policy, uniform_policy(model), horizon,
                  main.base.uniform.log_survival, main.base.uniform_log_beta))
    for run in tiny:
        rng = np.random.default_rng(run.seed)
        pairs.append((run.model, random_policy(rng, run.model, run.horizon),
                      random_policy(rng, run.model, run.horizon), run.horizon, None, None))
    for m, q, p, h, known_log_p, log_beta in pairs:
        fe = free_energy(m, q, p, h, log_beta=log_beta)
        # log P(Ā_T|π) by the forward filter (evaluate), not the backward pass of free_energy.
        log_p = evaluate(m, p, h).log_survival if known_log_p is None else known_log_p
        worst_eq = max(worst_eq, abs(log_p - fe.neg_free_energy - fe.kl_posterior))
        worst_le = max(worst_le, fe.neg_free_energy - log_p)
        if known_log_p is None:  # a tiny model: the trajectory sums too
            bf = brute_force(m, p, h, q_policy=q)
            worst_eq = max(worst_eq, abs(bf.log_survival - bf.neg_free_energy - bf.kl_posterior),
                           abs(fe.neg_free_energy - bf.neg_free_energy),
                           abs(fe.kl_posterior - bf.kl_posterior))
    return [_result("C1", worst_eq, {"pairs": len(pairs)}),
            _result("C2", max(0.0, worst_le), {"max_neg_f_minus_log_p": worst_le})]


def check_c3(tiny: list[TinyRun], n_perturb: int = 30) -> CheckResult:
    worst = -np.inf
    for run in tiny:
        rng = np.random.default_rng(1000 + run.seed)
        q = run.soft.policy
        at_q = free_energy(run.model, q, q, run.horizon).neg_free_energy
        for _ in range(n_perturb):
            noise = np.exp(rng.normal(scale=rng.choice([1e-3, 0.1, 1.0]), size=q.table.shape))
            pert = q.table * noise
            pert /= pert.sum(axis=-1, keepdims=True)
            other = free_energy(run.model, q, markov_policy(run.model, pert, atol=1e-9),
                                run.horizon).neg_free_energy
            worst = max(worst, other - at_q)
    return _result("C3", max(0.0, worst), {"max_improvement": worst,
                                            "perturbations": n_perturb * len(tiny)})


#: Seed of C4's Monte Carlo estimate on the model under study.
C4_MC_SEED = 4
#: The largest model on which C7's identity (★) is computed directly (three passes).
STAR_MAX_STATES = 20_000


def _log_no_fatal(model: SurvivalModel, policy, horizon: int) -> float:
    """log P_π(no zero-survival pair in T steps): the survival of the same chain with p ← [p > 0]."""
    if not np.any(model.survival == 0):
        return 0.0
    alive = SurvivalModel(model.transition_matrix, (model.survival > 0).astype(np.float64),
                          model.initial)
    return evaluate(alive, policy, horizon).log_survival


def check_c4(main: MainRun, tiny: list[TinyRun], mc_episodes: int = 2000) -> CheckResult:
    worst = 0.0
    for res in [main.soft] + [r.soft for r in tiny]:
        neg_f = _history(res, "neg_free_energy")
        jt = _history(res, "expected_log_reward")
        worst = max(worst, float(np.max(relative(neg_f, jt))))
    for run in tiny:  # the trajectory sums at the final policy
        pol = run.soft.policy
        bf = brute_force(run.model, pol, run.horizon, q_policy=pol)
        worst = max(worst, abs(bf.neg_free_energy - run.soft.history[-1].neg_free_energy),
                    abs(bf.expected_log_reward - run.soft.history[-1].expected_log_reward))
    # The model under study: −F and T·J_T above are one sum by two names there; set both
    # against a seeded Monte Carlo mean of Σ log p under the final policy (its 1 − 1e-6 CI).
    last = main.soft.history[-1]
    mc = monte_carlo_log_reward(main.base.model, main.soft.policy, main.base.horizon, mc_episodes,
                                np.random.default_rng(C4_MC_SEED))
    log_no_fatal = _log_no_fatal(main.base.model, main.soft.policy, main.base.horizon)
    excess = max(mc_excess_extended(mc, last.neg_free_energy, log_no_fatal),
                 mc_excess_extended(mc, last.expected_log_reward, log_no_fatal))
    return _result("C4", max(worst, excess),
                   {"mc_mean": mc.mean, "mc_half_width": mc.half_width, "mc_episodes": mc.n,
                    "neg_free_energy": last.neg_free_energy,
                    "expected_log_reward": last.expected_log_reward})


def check_c5(main: MainRun, tiny: list[TinyRun]) -> CheckResult:
    worst = 0.0
    for res in [main.soft] + [r.soft for r in tiny]:
        neg_f = _history(res, "neg_free_energy")
        e_val = _history(res, "e_step_value")
        # e_step_k ≤ −F_k (the M-step drops a KL ≥ 0) ≤ e_step_{k+1} ≤ −F_{k+1}
        chain = np.empty(2 * len(neg_f))
        chain[0::2], chain[1::2] = e_val, neg_f
        drops = difference(chain[:-1], chain[1:])
        worst = max(worst, float(np.max(scaled(drops, chain[1:]))))
    return _result("C5", max(0.0, worst))


def check_c6(tiny: list[TinyRun]) -> CheckResult:
    from survival_em.mdp.convex import convex_e_step

    worst = 0.0
    for run in tiny[:4]:
        prior = random_policy(np.random.default_rng(run.seed), run.model, run.horizon)
        analytic = soft_bellman_e_step(run.model, prior, run.horizon)
        exact_f = free_energy(run.model, analytic.policy, prior, run.horizon).neg_free_energy
        convex = convex_e_step(run.model, prior, run.horizon)
        worst = max(worst, abs(convex.value - analytic.value), abs(exact_f - analytic.value))
    return _result("C6", worst, {"models": min(4, len(tiny))})


def check_c7(main: MainRun, tiny: list[TinyRun]) -> CheckResult:
    """gap_k = max T·J_T − T·J_T(π^k) ≤ KL(P_π*‖P_π⁰)/k = T log A / k for uniform π⁰."""
    worst = -np.inf
    final_gaps = []
    for model, horizon, res in ([(main.base.model, main.base.horizon, main.soft)]
                                + [(r.model, r.horizon, r.soft) for r in tiny]):
        best = (main.base.vi.value if model is main.base.model
                else value_iteration(model, horizon).value)
        jt = _history(res, "expected_log_reward")
        k = np.arange(1, len(jt) + 1)
        bound = horizon * np.log(model.n_actions) / k
        gaps = difference(best, jt)  # 0 when both are −inf: every policy is then optimal
        worst = max(worst, float(np.max(gaps - bound)))
        final_gaps.append(float(gaps[-1]))
    # The identity (★) itself, π = π_VI (deterministic) and π^k uniform, on the tiny models and
    # on the model under study (on a large one, on its 3 × 1 version when it is the paper grid).
    star = [star_residual(r.model, value_iteration(r.model, r.horizon).policy,
                          uniform_policy(r.model), r.horizon) for r in tiny]
    model, horizon = main.base.model, main.base.horizon
    star_on = "model"
    if model.n_states > STAR_MAX_STATES:
        if model.metadata.get("builder") == "paper_grid":
            from survival_em.worlds.grid import paper_grid

            params = dict(model.metadata["params"], width=3, height=1)
            # planned on its state, as the MDP rows are (its beliefs are point masses: Q6)
            model, star_on = paper_grid(**params).fully_observed(), "paper grid 3 × 1"
        else:
            model = star_on = None
    if model is not None:
        pi = main.base.vi.policy if model is main.base.model else value_iteration(model, horizon).policy
        star.append(star_residual(model, pi, uniform_policy(model), horizon))
    return _result("C7", max(0.0, worst, *star),
                   {"max_gap_minus_bound": worst, "final_gap_main": final_gaps[0],
                    "final_gap_tiny_max": max(final_gaps[1:] or [0.0]),
                    "star_residual_max": max(star), "star_on": star_on})


def check_c8(main: MainRun) -> CheckResult:
    worst = 0.0
    for res in (r for r in (main.soft, main.posterior) if r is not None):
        gap = difference(_history(res, "log_survival"), _history(res, "expected_log_reward"))
        kl = _history(res, "kl_to_posterior")
        worst = max(worst, float(np.max(relative(kl, gap))), float(np.max(-kl)))
    return _result("C8", worst)


def check_c9(main: MainRun, tiny: list[TinyRun]) -> list[CheckResult]:
    base = main.base
    gap = difference(base.dp.log_survival, base.vi_eval.log_survival)
    tiny_gaps = []
    for run in tiny:
        vi = value_iteration(run.model, run.horizon)
        tiny_gaps.append(survival_dp(run.model, run.horizon).log_survival
                         - evaluate(run.model, vi.policy, run.horizon).log_survival)
    from survival_em.worlds.counterexamples import c9_gap_example

    ex = c9_gap_example()
    ex_gap = (survival_dp(ex.model, ex.horizon).log_survival
              - evaluate(ex.model, value_iteration(ex.model, ex.horizon).policy,
                         ex.horizon).log_survival)
    detail = {"gap_nats_main": gap, "ratio_main": float(np.exp(gap)),
              "gap_nats_tiny_max": max(tiny_gaps, default=None), "gap_nats_example": ex_gap,
              "ratio_example": float(np.exp(ex_gap))}
    return [_result("C9", max([gap, ex_gap, *tiny_gaps]), detail,
                    f"gap log P(π_DP) − log P(π_VI): model {gap:.2e}, example {ex_gap:.3g} nats "
                    f"(×{np.exp(ex_gap):.3g})")]


def check_c10(main: MainRun, tiny: list[TinyRun]) -> CheckResult:
    worst = 0.0
    for model, horizon, res, init in (
            [(main.base.model, main.base.horizon, main.posterior, main.soft_initial_log_survival)]
            + [(r.model, r.horizon, r.posterior, None) for r in tiny]):
        log_p = _history(res, "log_survival")
        if init is None:
            init = evaluate(model, uniform_policy(model), horizon).log_survival
        seq = np.concatenate([[init], log_p])
        best = (main.base.dp.log_survival if model is main.base.model
                else survival_dp(model, horizon).log_survival)
        worst = max(worst, float(np.max(scaled(difference(seq[:-1], seq[1:]), seq[1:]))),
                    float(np.max(scaled(difference(seq, best), seq))))
    return _result("C10", max(0.0, worst))


def check_c11(main: MainRun) -> CheckResult:
    from survival_em.worlds.counterexamples import c11_counterexample

    seq = np.concatenate([[main.soft_initial_log_survival], _history(main.soft, "log_survival")])
    main_drop = float(np.max(difference(seq[:-1], seq[1:])))
    ex = c11_counterexample()
    res = run_em(ex.model, ex.horizon, ex.iterations, progress=False)
    ex_seq = np.concatenate([[evaluate(ex.model, uniform_policy(ex.model), ex.horizon).log_survival],
                             _history(res, "log_survival")])
    ex_drop = float(np.max(ex_seq[:-1] - ex_seq[1:]))
    verdict = "no: counterexample" if ex_drop > 1e-12 else "no counterexample found"
    return _result("C11", ex_drop, {"max_drop_main": main_drop, "max_drop_example": ex_drop,
                                    "example_log_survival": ex_seq.tolist()},
                   f"soft-Bellman EM monotone in log P? {verdict} (drop {ex_drop:.3g} nats)")


def check_c13(main: MainRun) -> CheckResult:
    """The degeneracy of the RL objective under unavoidable sure death, on the model and on
    :func:`~survival_em.worlds.counterexamples.degenerate_example` (a finding)."""
    from survival_em.mdp.death import rl_objective_reach
    from survival_em.worlds.counterexamples import degenerate_example

    base = main.base
    reach = rl_objective_reach(base.model, base.horizon)
    ex = degenerate_example()
    ex_reach = rl_objective_reach(ex.model, ex.horizon)
    ex_vi = value_iteration(ex.model, ex.horizon)
    # The example is degenerate by the support recursion and by VI's own −inf, independently.
    example_ok = ex_reach.degenerate and ex_vi.value == -np.inf and ex.gap > 0
    spread = difference(base.dp.log_survival, base.vi_eval.log_survival)
    if reach.degenerate:
        where = f"T·J_T = −inf ∀π on the model (π_VI {spread:.3g} nats < DP)"
    else:
        where = "the model: T·J_T finite for some π"
    detail = {"model_degenerate": reach.degenerate,
              "model_unavoidable_starts": reach.unavoidable_starts[:20].tolist(),
              "model_dead_states": int(reach.dead_states.size),
              "model_fatal_pairs": reach.fatal_pairs,
              "model_vi_value": base.vi.value, "model_gap_dp_minus_vi": spread,
              "example_horizon": ex.horizon, "example_vi_log_survival": ex.vi_log_survival,
              "example_optimal_log_survival": ex.optimal_log_survival,
              "example_gap": ex.gap, "example_degenerate": bool(example_ok)}
    return _result("C13", ex.gap if example_ok else np.inf, detail,
                   f"sure death: {where}; example: −inf ∀π, π_VI {ex.gap:.3g} nats < DP")


def check_c12(seeds) -> CheckResult:
    from survival_em.mdp.reward_mdp import from_reward_mdp

    worst = 0.0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        base = random_model(rng, 4, 3)
        rewards = rng.uniform(-5, 3, size=(4, 3))
        model = from_reward_mdp(base.dense_transitions(), rewards, base.initial)
        horizon = 5
        vi = value_iteration(model, horizon)
        # Plain backward recursion on R, independent of the survival model.
        dense = base.dense_transitions()
        v = np.zeros(4)
        for _ in range(horizon):
            v = (rewards + np.einsum("ast,t->sa", dense, v)).max(axis=1)
        worst = max(worst, abs(vi.value - (base.initial @ v - horizon * model.metadata["reward_offset"])))
    return _result("C12", worst)


def check_claims(main: MainRun, tiny: list[TinyRun], only: set[str] | None = None,
                 timings: Timings | None = None) -> list[CheckResult]:
    """Run the ledger (or the claims in ``only``); each claim's check timed in ``timings``."""
    timings = Timings() if timings is None else timings
    have = {"soft-bellman": main.soft is not None, "posterior": main.posterior is not None}

    def want(cid):
        return (only is None or cid in only) and have.get(NEEDS.get(cid, ""), True)

    out: list[CheckResult] = []
    if want("C1") or want("C2"):
        out += [r for r in timings.run("claims C1, C2", check_c1_c2, main, tiny) if want(r.id)]
    steps = [("C3", lambda: check_c3(tiny)), ("C4", lambda: check_c4(main, tiny)),
             ("C5", lambda: check_c5(main, tiny)), ("C6", lambda: check_c6(tiny)),
             ("C7", lambda: check_c7(main, tiny)), ("C8", lambda: check_c8(main))]
    for cid, fn in steps:
        if want(cid):
            out.append(timings.run(f"claim {cid}", fn))
    if want("C9"):
        out += timings.run("claim C9", check_c9, main, tiny)
    for cid, fn in [("C10", lambda: check_c10(main, tiny)), ("C11", lambda: check_c11(main)),
                    ("C12", lambda: check_c12(range(4))), ("C13", lambda: check_c13(main)),
                    ("D1", check_d1), ("G1", check_g1)]:
        if want(cid):
            out.append(timings.run(f"claim {cid}", fn))
    return out
