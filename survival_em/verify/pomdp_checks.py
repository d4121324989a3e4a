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
        o = policy_class_ordering(model, t, seeds=(0,), em_iterations=its,
                                  progress=False)  # a stage of verify's own progress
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


#: The horizon of the model's POMDP rows: H = min(T, MODEL_POMDP_HORIZON).
MODEL_POMDP_HORIZON = 8
#: The two objectives, in the order of every (T·J_T, log P) pair of the rows.
_OBJECTIVES = ("expected_log_reward", "log_survival")


def _optima(model, horizon: int) -> dict:
    """Per objective, the history-dependent optimum (exact, or a bracket) and its policy graph."""
    from survival_em.pomdp.optimum import pomdp_optimum

    return {obj: pomdp_optimum(model, horizon, obj) for obj in _OBJECTIVES}


def _em_levels(model, h: int, iterations: int, policy_class: str, timings):
    """Gradient EM (or belief EM) of ``policy_class``, and the memoryless and controller levels of
    the ordering: {name: (T·J_T, log P)}, with (result, C4, C5, certified) of ``policy_class``."""
    from survival_em.algorithm1 import run_em
    from survival_em.verify.extended import difference

    def gradient(cls):
        return timings.run(f"POMDP rows on the model: {cls} gradient EM", run_em, model, h, iterations,
                           e_step="gradient", policy_class=cls, progress=False)

    if policy_class == "belief":
        from survival_em.pomdp.belief_planning import belief_em

        res = timings.run("POMDP rows on the model: belief EM", belief_em, model, h, iterations)
        c4, c5, certified = res.c4_residual, max(0.0, res.c5_worst_decrease), True
    else:
        res = gradient(policy_class)
        neg_f = np.array([r.neg_free_energy for r in res.history])
        jt = np.array([r.expected_log_reward for r in res.history])
        c4 = float(np.max(np.abs(difference(neg_f, jt))))
        c5 = float(max(0.0, np.max(difference(neg_f[:-1], neg_f[1:])))) if len(neg_f) > 1 else 0.0
        certified = res.c5_certified
    runs = {policy_class: res}
    for cls in ("memoryless", policy_class if policy_class.startswith("fsc:") else "fsc:2"):
        if cls not in runs:
            runs[cls] = gradient(cls)
    levels = {f"{cls} EM": (r.history[-1].expected_log_reward, r.history[-1].log_survival)
              for cls, r in runs.items()}
    return levels, res, c4, c5, certified


def _graph_residual(model, h: int, opt) -> float:
    """|the policy graph's value − the producer's own|, relative; and by fsc_evaluate when it fits."""
    from survival_em.core.errors import PolicyError
    from survival_em.pomdp.fsc import fsc_evaluate
    from survival_em.pomdp.policy_graph import plan_controller
    from survival_em.verify.extended import relative

    res = float(relative(opt.lower, opt.planner_value))
    try:
        ctrl = plan_controller(model, opt.policy)
    except PolicyError:  # too large to write densely: the forward pass alone
        return res
    return max(res, float(relative(getattr(fsc_evaluate(model, ctrl, h), opt.objective), opt.lower)))


def model_pomdp_checks(model, horizon: int, iterations: int = 30, about: str = "the model",
                       timings=None, policy_class: str = "memoryless") -> list[CheckResult]:
    """The POMDP rows on the model under study (a POMDP file): Q2, Q3, Q5, Q9, Q10, Q11 about it.

    At H = min(T, :data:`MODEL_POMDP_HORIZON`): gradient EM of ``policy_class`` (memoryless or
    fsc:N: Algorithm 1's parametric E-step; or Algorithm 1 on beliefs for "belief"), its C4 (Q2)
    and C5 (Q3) residuals; the history-dependent optimum of each objective by
    :func:`~survival_em.pomdp.optimum.pomdp_optimum` (exact by alpha vectors where they reach,
    else the certified bracket [lower, upper]) with its policy graph; and

    * Q5, the ordering for both objectives: memoryless EM, N-node controller EM (each ≤ upper:
      checked; memoryless ≤ controller reported, not a theorem for the levels EM finds) ≤
      [lower ≤ upper] ≤ the fully observed optimum (VI / survival DP on the hidden state);
    * Q9, the optimum's policy graph scored by :func:`~survival_em.pomdp.policy_graph.evaluate_plan`
      equals its producer's value (the alpha planner's optimum, or the point-based backups), and
      :func:`~survival_em.pomdp.fsc.fsc_evaluate` on it as a controller agrees (when it fits);
    * Q10, the fraction of the optimum that ``policy_class`` 's EM reaches: P(Ā_H | π_EM) / P*
      (survival, in [e^{lo − upper}, e^{lo − lower}]) and T·J_H* − T·J_H(π_EM) (reward);
      residual: how far EM's level exceeds the upper bound;
    * Q11, the objective mismatch at the POMDP level: the reward-optimal graph's log P(Ā_H)
      against the survival optimum (and the survival-optimal graph's T·J_H against the reward
      optimum); residual: how far either exceeds its optimum's upper bound; the mismatch
      (lower_S − log P(π_R*)) is reported in the detail.
    """
    from survival_em.verify.extended import difference
    from survival_em.verify.timing import Timings

    timings = Timings() if timings is None else timings
    h = min(horizon, MODEL_POMDP_HORIZON)
    opt = timings.run("POMDP rows on the model: the history-dependent optima", _optima, model, h)
    levels, res, c4, c5, certified = _em_levels(model, h, iterations, policy_class, timings)
    observed = model.fully_observed()
    mdp = (value_iteration(observed, h).value, survival_dp(observed, h).log_survival)
    lower = tuple(opt[o].lower for o in _OBJECTIVES)
    upper = tuple(opt[o].upper for o in _OBJECTIVES)

    def over(x, y) -> float:  # how far x exceeds y (0 when x ≤ y), in the extended reals
        return max(0.0, float(difference(x, y)))

    q5 = max([over(v[i], upper[i]) for v in levels.values() for i in (0, 1)]
             + [over(lower[i], upper[i]) for i in (0, 1)] + [over(upper[i], mdp[i]) for i in (0, 1)])
    exact = all(opt[o].exact for o in _OBJECTIVES)
    hist = "exact" if exact else "[lower, upper]"
    detail = {"horizon": h, "policy_class": policy_class,
              "levels": {**{k: list(v) for k, v in levels.items()},
                         "history-dependent lower": list(lower), "history-dependent upper": list(upper),
                         "fully observed": list(mdp)},
              "history_methods": {o: opt[o].method for o in _OBJECTIVES}}
    ctrl_name = [k for k in levels if k.startswith("fsc:")][0]
    mem, ctrl = levels["memoryless EM"], levels[ctrl_name]
    detail["memoryless_le_controller"] = [bool(mem[i] <= ctrl[i]) for i in (0, 1)]
    last = (res.history[-1].expected_log_reward, res.history[-1].log_survival)
    with np.errstate(over="ignore"):
        fraction = [float(np.exp(difference(last[1], upper[1]))),
                    float(np.exp(difference(last[1], lower[1])))]
    q10 = over(last[0], upper[0]) + over(last[1], upper[1])
    reward_opt, surv_opt = opt["expected_log_reward"], opt["log_survival"]
    mismatch = {"log_survival_of_reward_optimum": reward_opt.values.log_survival,
                "survival_optimum": [surv_opt.lower, surv_opt.upper],
                "log_survival_lost": float(difference(surv_opt.lower, reward_opt.values.log_survival)),
                "expected_log_reward_of_survival_optimum": surv_opt.values.expected_log_reward,
                "reward_optimum": [reward_opt.lower, reward_opt.upper],
                "expected_log_reward_lost": float(difference(reward_opt.lower,
                                                             surv_opt.values.expected_log_reward))}
    q11 = max(over(reward_opt.values.log_survival, surv_opt.upper),
              over(surv_opt.values.expected_log_reward, reward_opt.upper))
    rows = [
        _check("Q2", f"POMDP {policy_class} EM on the model (H = {h}): −F = T·J_T (C4)", c4, 1e-10),
        CheckResult("Q3", f"POMDP {policy_class} EM on the model (H = {h}): −F non-decreasing (C5"
                          f"{'' if certified else '; an inner ascent ended below its start'})",
                    c5, 1e-10, bool(c5 <= 1e-10 or not certified), not certified),
        _check("Q5", f"on the model (H = {h}): memoryless EM, {ctrl_name} ≤ "
                     f"history-dependent {hist} ≤ MDP (both objectives)", q5, 1e-10, detail),
        _check("Q9", f"on the model (H = {h}): the optimum's policy graph scores its planner's value "
                     f"({', '.join(sorted({opt[o].method for o in _OBJECTIVES}))}; forward pass, FSC)",
               max(_graph_residual(model, h, opt[o]) for o in _OBJECTIVES), 1e-10,
               {o: {"lower": opt[o].lower, "upper": opt[o].upper, "planner_value": opt[o].planner_value,
                    "exact": opt[o].exact, "graph_nodes": list(opt[o].policy.n_nodes)} for o in _OBJECTIVES}),
        _check("Q10", f"on the model (H = {h}): {policy_class} EM reaches P(Ā_H) × "
                      f"{fraction[0]:.4g}{'' if exact else f'..{fraction[1]:.4g}'} of the optimum, "
                      f"T·J_H {difference(lower[0], last[0]):.4g} below", q10, 1e-10,
               {"survival_fraction": fraction, "expected_log_reward_gap": [
                   float(difference(lower[0], last[0])), float(difference(upper[0], last[0]))],
                "em_level": list(last)}),
        _check("Q11", f"on the model (H = {h}): the reward-optimal policy loses "
                      f"{mismatch['log_survival_lost']:.4g} nats of log P(Ā_H) to the survival optimum",
               q11, 1e-10, mismatch),
    ]
    return [r._replace(about=about) for r in rows]
