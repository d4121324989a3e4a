"""The POMDP rows of ``python -m survival_em.verify`` (small POMDPs, exact).

Each check is a pure function returning :class:`~survival_em.verify.checks.CheckResult`
rows; ids ``Q1``–``Q8``. The policy class of the parametric E-step is chosen by
``--policy-class`` (``memoryless``, ``fsc:N`` or ``belief``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize._numdiff import approx_derivative

from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.verify.checks import CheckResult, _check
from survival_em.worlds.random_models import random_model

__all__ = ["pomdp_checks", "model_pomdp_checks", "POLICY_CLASSES", "MODEL_POMDP_HORIZON"]

POLICY_CLASSES = ("memoryless", "belief")  # and "fsc:N", N >= 1


def _gradient_check(seed: int = 7) -> CheckResult:
    """The exact gradient of −F(φ, θ) against 3-point finite differences."""
    from survival_em.pomdp.gradient import neg_free_energy_and_grad

    model = random_model(seed, 4, 3, 3)
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(3, 3))
    phi = rng.normal(size=(3, 3))
    exact = neg_free_energy_and_grad(model, phi, theta, 5).grad

    def value(x):
        return neg_free_energy_and_grad(model, x.reshape(3, 3), theta, 5, want_grad=False).value

    numeric = approx_derivative(value, phi.ravel(), method="3-point").reshape(3, 3)
    return _check("Q1", "POMDP: exact ∂(−F)/∂φ = 3-point finite differences",
                  float(np.max(np.abs(exact - numeric))), 1e-8)


def _em_rows(policy_class: str, horizon: int, iterations: int) -> list[CheckResult]:
    """Gradient EM (or belief EM) on the aliased rooms: C4, C5 and the optimum it reaches."""
    from survival_em.pomdp.memoryless import (
        aliased_memoryless_optimum,
        aliased_pomdp,
        best_deterministic_memoryless,
    )

    model = aliased_pomdp()
    if policy_class == "belief":
        from survival_em.pomdp.belief_planning import belief_em, belief_value_iteration

        res = belief_em(model, horizon, iterations)
        target = belief_value_iteration(model, horizon).value
        c4 = res.c4_residual
        c5 = max(0.0, res.c5_worst_decrease)
        certified = True
    else:
        from survival_em.algorithm1 import run_em

        res = run_em(model, horizon, iterations, e_step="gradient", policy_class=policy_class,
                     progress=False)
        neg_f = np.array([r.neg_free_energy for r in res.history])
        jt = np.array([r.expected_log_reward for r in res.history])
        c4 = float(np.max(np.abs(neg_f - jt)))
        c5 = float(max(0.0, np.max(neg_f[:-1] - neg_f[1:]))) if len(neg_f) > 1 else 0.0
        certified = res.c5_certified
        target = aliased_memoryless_optimum(horizon).expected_log_reward
    reached = res.history[-1].expected_log_reward
    best_det = best_deterministic_memoryless(model, horizon).expected_log_reward
    rows = [
        _check("Q2", f"POMDP {policy_class} EM: after the M-step −F = T·J_T (C4)", c4, 1e-10),
        CheckResult("Q3", f"POMDP {policy_class} EM: −F non-decreasing (C5; "
                          f"{'certified' if certified else 'an inner ascent ended below its start'})",
                    c5, 1e-10, bool(c5 <= 1e-10 or not certified), not certified),
    ]
    if policy_class == "memoryless":
        # The stochastic memoryless optimum (closed form) beats every deterministic policy.
        rows.append(_check(
            "Q4", f"aliased rooms: memoryless EM ({iterations} it.) reaches the exact optimum "
                  f"{target:.6f} (best deterministic {best_det:.4f})",
            abs(target - reached), 1e-10,
            {"reached": reached, "optimum": target, "best_deterministic": best_det}))
    elif policy_class == "belief":
        # Soft-Bellman EM on the belief MDP: C7's bound 0 ≤ gap_K ≤ T log A / K.
        gap, bound = target - reached, horizon * np.log(model.n_actions) / iterations
        rows.append(_check(
            "Q4", f"aliased rooms: belief EM gap to the belief optimum {gap:.2e} ≤ T log A / K",
            max(0.0, gap - bound, -gap), 1e-10,
            {"reached": reached, "optimum": target, "bound": bound}))
    return rows


def _ordering_rows(horizon: int) -> list[CheckResult]:
    """The ordering of policy classes (both objectives) on three POMDPs, the tiger's gaps, the grid."""
    from survival_em.pomdp.memoryless import aliased_pomdp
    from survival_em.pomdp.ordering import policy_class_ordering
    from survival_em.worlds.pomdps import grid_beliefs_are_point_masses, small_paper_grid, tiger_pomdp

    worst = 0.0
    detail = {}
    orders = {}
    for name, model, t, its in (("tiger", tiger_pomdp(), 8, 15), ("aliased rooms", aliased_pomdp(), 10, 30),
                                ("random POMDP", random_model(3, 3, 2, 2), horizon, 10)):
        o = policy_class_ordering(model, t, seeds=(0,), em_iterations=its)
        orders[name] = o
        worst = max(worst, o.residual)
        detail[name] = {"horizon": t, "levels": [lv._asdict() for lv in o.levels],
                        "memory_gain": o.memory_gain}
    # the tiger: memory matters for both objectives, between the exact levels
    tiger = orders["tiger"]
    gaps = []
    for i in (1, 2):
        exact = [tiger.levels[k][i] for k in (0, 2, 4, 5)]  # det. memoryless, det. 2-node, belief, MDP
        gaps += list(np.diff(exact))
    grid = grid_beliefs_are_point_masses(small_paper_grid(), 4)
    return [
        _check("Q5", "every level found (memoryless, 2-node controller) ≤ belief optimum ≤ MDP; "
                     "exact det. memoryless ≤ exact det. 2-node (T·J_T, log P; 3 POMDPs)",
               max(0.0, worst), 1e-10, detail),
        _check("Q8", f"tiger (T = 8): memory matters — exact det. memoryless < det. 2-node < belief "
                     f"< MDP for both objectives (smallest gap {min(gaps):.3f})",
               max(0.0, 1e-10 - min(gaps)), 0.0, {"gaps": gaps}),
        _check("Q6", "small paper grid: beliefs are point masses; belief optima = MDP optima",
               max(grid.value_residual, grid.log_survival_residual)
               + (0.0 if grid.point_masses else np.inf), 1e-10),
    ]


def _belief_planner_row(horizon: int) -> CheckResult:
    """When observations identify the state, the belief optima equal the MDP optima."""
    from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration

    model = random_model(5, 4, 2)  # fully observed: o = s
    res = max(abs(belief_value_iteration(model, horizon).value
                  - value_iteration(model, horizon).value),
              abs(belief_survival_dp(model, horizon).log_survival
                  - survival_dp(model, horizon).log_survival))
    return _check("Q7", "o = s: belief VI and survival DP = MDP optima", res, 1e-10)


def pomdp_checks(policy_class: str = "memoryless", horizon: int = 6,
                 iterations: int = 80, timings=None) -> list[CheckResult]:
    """All POMDP rows for the chosen policy class (each producer timed in ``timings``, a
    :class:`~survival_em.verify.timing.Timings`)."""
    from survival_em.verify.timing import Timings

    timings = Timings() if timings is None else timings
    rows = ([timings.run("POMDP gradient vs finite differences", _gradient_check)]
            + timings.run(f"POMDP {policy_class} EM on the aliased rooms", _em_rows, policy_class,
                          horizon, iterations)
            + timings.run("POMDP policy-class ordering (tiger, rooms, random), small grid",
                          _ordering_rows, horizon)
            + [timings.run("POMDP belief planners, o = s", _belief_planner_row, horizon)])
    return sorted(rows, key=lambda r: int(r.id[1:]))


#: The longest horizon the model's POMDP rows try (halved until the exact belief planner fits).
MODEL_POMDP_HORIZON = 8


def _belief_optima(model, horizon: int):
    """(H, belief VI, belief survival DP) at the largest H ≤ ``horizon`` (halving) that fits."""
    from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
    from survival_em.pomdp.belief_space import BeliefSpaceTooLarge

    h = horizon
    while True:
        try:
            return h, belief_value_iteration(model, h), belief_survival_dp(model, h)
        except BeliefSpaceTooLarge:
            if h == 1:
                raise
            h = max(1, h // 2)


def model_pomdp_checks(model, horizon: int, iterations: int = 30, about: str = "the model",
                       timings=None, policy_class: str = "memoryless") -> list[CheckResult]:
    """The POMDP rows on the model under study (a POMDP file): Q2, Q3 and Q5 about it.

    At H = min(T, :data:`MODEL_POMDP_HORIZON`), halved until the exact belief planner fits:
    gradient EM of ``policy_class`` (memoryless or fsc:N: Algorithm 1's parametric E-step; or
    Algorithm 1 on beliefs for "belief") on the model, its C4 (Q2) and C5 (Q3) residuals; and
    the ordering (Q5) for both objectives: the EM policy's exact level ≤
    the history-dependent optimum (belief VI / belief survival DP) ≤ the fully observed
    optimum (VI / survival DP on the hidden state). The detail holds every level and the
    fraction of the belief optimum's survival that the EM policy reaches.
    """
    from survival_em.algorithm1 import run_em
    from survival_em.verify.extended import difference
    from survival_em.verify.timing import Timings

    timings = Timings() if timings is None else timings
    h, bvi, bdp = timings.run("POMDP rows on the model: belief optima",
                              _belief_optima, model, min(horizon, MODEL_POMDP_HORIZON))
    if policy_class == "belief":
        from survival_em.pomdp.belief_planning import belief_em

        res = timings.run("POMDP rows on the model: belief EM", belief_em, model, h, iterations)
        c4, c5, certified = res.c4_residual, max(0.0, res.c5_worst_decrease), True
    else:
        res = timings.run(f"POMDP rows on the model: {policy_class} gradient EM", run_em, model,
                          h, iterations, e_step="gradient", policy_class=policy_class,
                          progress=False)
        neg_f = np.array([r.neg_free_energy for r in res.history])
        jt = np.array([r.expected_log_reward for r in res.history])
        c4 = float(np.max(np.abs(difference(neg_f, jt))))
        c5 = float(max(0.0, np.max(difference(neg_f[:-1], neg_f[1:])))) if len(neg_f) > 1 else 0.0
        certified = res.c5_certified
    observed = model.fully_observed()
    mdp = (value_iteration(observed, h).value, survival_dp(observed, h).log_survival)
    last = res.history[-1]
    levels = {f"{policy_class} EM": (last.expected_log_reward, last.log_survival),
              "history-dependent": (bvi.value, bdp.log_survival), "fully observed": mdp}
    chain = list(levels.values())
    worst = max(max(0.0, float(difference(lo[i], hi[i])))
                for lo, hi in zip(chain[:-1], chain[1:], strict=True) for i in (0, 1))
    detail = {"horizon": h, "policy_class": policy_class,
              "levels": {k: list(v) for k, v in levels.items()},
              "survival_fraction_of_belief_optimum": float(np.exp(last.log_survival
                                                                 - bdp.log_survival))}
    rows = [
        _check("Q2", f"POMDP {policy_class} EM on the model (H = {h}): −F = T·J_T (C4)", c4, 1e-10),
        CheckResult("Q3", f"POMDP {policy_class} EM on the model (H = {h}): −F non-decreasing (C5"
                          f"{'' if certified else '; an inner ascent ended below its start'})",
                    c5, 1e-10, bool(c5 <= 1e-10 or not certified), not certified),
        _check("Q5", f"on the model (H = {h}): {policy_class} EM ≤ belief optimum ≤ MDP (both "
                     "objectives)", worst, 1e-10, detail),
    ]
    return [r._replace(about=about) for r in rows]
