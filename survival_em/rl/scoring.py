"""Exact scoring of an agent: its survival curve, values and regrets, with no sampling.

An RL agent trained in a simulator is a policy over observations (a probability table, or
a Q-table read greedily or ε-greedily, :func:`q_table_policy`). :func:`score_policy`
computes, exactly and from the model's own arrays (the ones the simulator samples from),
S(t), the median and mean lifetime, log P(Ā_T | π), T·J_T(π), the discounted value
(:mod:`survival_em.mdp.discounted`) and the regrets against the ground truths of
:mod:`survival_em.rl.reference`. The paper grid's lifetime statistics (battery at death,
objects eaten) are in :mod:`survival_em.rl.lifetime`.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import NamedTuple

import numpy as np

from survival_em.core.checks import check_discount, check_horizon
from survival_em.core.errors import HorizonError, ModelError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_policy_horizon,
    observation_policy,
)
from survival_em.core.progress import progress as progress_reporter
from survival_em.mdp.discounted import DEFAULT_DISCOUNT, discounted_value
from survival_em.mdp.inference import evaluate
from survival_em.rl.reference import GroundTruth, Reference, _ground_truth

__all__ = [
    "Regret",
    "Score",
    "q_table_policy",
    "score_policy",
]




# -- policies from Q-tables ----------------------------------------------------------------------
def q_table_policy(model: SurvivalModel, q_table, epsilon: float = 0.0) -> Policy:
    """The greedy or ε-greedy observation policy of a Q-table.

        g(o)      = min argmax_a Q(o, a)          (ties broken to the lowest action index)
        π(a | o)  = (1 − ε)·1[a = g(o)] + ε / A

    Parameters
    ----------
    model : SurvivalModel
    q_table : array (O, A)
        Finite action values per observation (for a fully observed model O = S).
    epsilon : float
        ε ∈ [0, 1]; 0 gives the greedy policy, 1 the uniform one.

    Returns
    -------
    Policy
        A stationary observation policy with an ``(O, A)`` float64 table.

    Raises
    ------
    PolicyError
        ``q_table`` is not ``(O, A)``, not real, or not finite; ``epsilon`` is not in [0, 1].
    """
    q = np.asarray(q_table)
    n_obs, n_act = model.n_observations, model.n_actions
    if q.shape != (n_obs, n_act):
        raise PolicyError(f"`q_table` has shape {q.shape}: expected ({n_obs}, {n_act}) (O, A)")
    if q.dtype == bool or not np.issubdtype(q.dtype, np.number) or np.iscomplexobj(q):
        raise PolicyError(f"`q_table` has dtype {q.dtype}: expected real numbers")
    q = q.astype(np.float64, copy=False)
    bad = ~np.isfinite(q)
    if bad.any():
        o, a = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), q.shape)
        raise PolicyError(f"`q_table[{o}, {a}]` is {float(q[o, a])!r}: action values must be finite")
    if isinstance(epsilon, bool) or not isinstance(epsilon, Real) or not 0 <= epsilon <= 1:
        raise PolicyError(f"`epsilon` is {epsilon!r}: expected a real number in [0, 1]")
    eps = float(epsilon)
    greedy = np.argmax(q, axis=1)  # the first maximum: the lowest index among ties
    probs = np.full((n_obs, n_act), eps / n_act)
    probs[np.arange(n_obs), greedy] += 1.0 - eps
    return observation_policy(model, probs)


# -- the discounted value ------------------------------------------------------------------------
class Regret(NamedTuple):
    """The gap between a reference and the agent (reference − agent: ≥ 0 against an optimum,
    negative against a baseline the agent beats).

    expected_log_reward: J_ref − T·J_T(π), in nats.
    log_survival: log S_ref(T) − log S_π(T), in nats.
    survival_ratio: S_π(T) / S_ref(T) = exp(−log_survival).
    discounted_value: V_ref − V_π; None when the two discounted values are not sums over
        the same times (a time-varying agent against an infinite-horizon reference).
    """

    expected_log_reward: float
    log_survival: float
    survival_ratio: float
    discounted_value: float | None

    def __repr__(self) -> str:
        disc = "—" if self.discounted_value is None else f"{self.discounted_value:.6g}"
        return (f"Regret(T·J_T {self.expected_log_reward:.6g}, log P(Ā_T) {self.log_survival:.6g}"
                f" (survival ratio {self.survival_ratio:.4g}), discounted {disc})")


class Score(NamedTuple):
    """The exact score of one policy over a horizon T (:func:`score_policy`).

    horizon, discount: T and γ.
    survival_curve: S(t) = P(A₁ = … = A_t = 1 | π) = P(L ≥ t), t = 0 .. T.
    log_survival_curve: log S(t), t = 0 .. T (finite where S(t) underflows).
    log_survival: log P(Ā_T | π) = log S(T).
    expected_log_reward: T·J_T(π) = E_π[Σ_{t<T} log p(s_t, a_t)] (process without death).
    median_lifetime: smallest m with S(m+1) ≤ 1/2; None when S(T) > 1/2.
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t).
    discounted_value: Σ_s P(s₀=s) V_π(s), V_π = E_π[Σ_t γᵗ log p(s_t, a_t)] on the process
        without death: the infinite sum for a stationary policy (a sparse solve), the sum
        over t < T for a time-varying one.
    discounted_error_bound: a bound on the error of ``discounted_value``.
    regret: against the optima: max T·J_T (value iteration), max log P(Ā_T) (survival DP),
        max discounted value (discounted value iteration).
    regret_uniform: against the uniform random policy (negative: better than uniform).
    regret_best_memoryless: against the ground truth's ``best_memoryless``, the best
        memoryless observation policy *found* (how: ``ground_truth.best_memoryless_method``),
        a lower bound on the class's optimum, not the optimum: a memoryless agent can have a
        negative regret against it, and so can an agent with memory.  None when the ground
        truth has none.
    ground_truth: the :class:`GroundTruth` used.
    """

    horizon: int
    discount: float
    survival_curve: np.ndarray
    log_survival_curve: np.ndarray
    log_survival: float
    expected_log_reward: float
    median_lifetime: int | None
    mean_lifetime: float
    discounted_value: float
    discounted_error_bound: float
    regret: Regret
    regret_uniform: Regret
    regret_best_memoryless: Regret | None
    ground_truth: GroundTruth

    def __repr__(self) -> str:
        from survival_em.core.display import table

        gt = self.ground_truth
        opt = (gt.max_expected_log_reward, gt.max_log_survival, gt.max_discounted_value)
        uni = gt.uniform
        ours = (self.expected_log_reward, self.log_survival, self.discounted_value)
        regret = self.regret
        reg = (regret.expected_log_reward, regret.log_survival, regret.discounted_value)
        ru = self.regret_uniform
        reg_u = (ru.expected_log_reward, ru.log_survival, ru.discounted_value)
        names = ("T·J_T", "log P(Ā_T)", "discounted")
        rows = [(names[i], ours[i], opt[i], reg[i],
                 (uni.expected_log_reward, uni.log_survival, uni.discounted_value)[i], reg_u[i])
                for i in range(3)]
        title = (f"Score over T = {self.horizon} (γ = {self.discount}): median lifetime "
                 f"{self.median_lifetime}, mean lifetime {self.mean_lifetime:.6g}, S(T) = "
                 f"{float(self.survival_curve[-1]):.6g}")
        if self.regret_best_memoryless is not None:
            rows.append(("regret vs best memoryless found (T·J_T, log P)",
                         self.regret_best_memoryless.expected_log_reward,
                         self.regret_best_memoryless.log_survival, "", "", ""))
        return table(title, rows, header=("", "agent", "optimum", "regret", "uniform",
                                          "regret vs uniform"))


def _regret(j_ref: float, log_s_ref: float, v_ref: float, v_ref_horizon: int | None,
            j: float, log_s: float, v: float, v_horizon: int | None) -> Regret:
    gap = log_s_ref - log_s
    return Regret(j_ref - j, gap, math.exp(-gap),
                  v_ref - v if v_ref_horizon == v_horizon else None)


def _regret_vs(ref: Reference, j: float, log_s: float, v: float, v_horizon: int | None) -> Regret:
    return _regret(ref.expected_log_reward, ref.log_survival, ref.discounted_value,
                   ref.discounted_horizon, j, log_s, v, v_horizon)


def _check_ground_truth(model: SurvivalModel, gt, horizon: int, gamma: float) -> GroundTruth:
    if not isinstance(gt, GroundTruth):
        raise PolicyError(f"`ground_truth` is a {type(gt).__name__}: expected a GroundTruth")
    if gt.horizon != horizon or gt.discount != gamma:
        raise HorizonError(
            f"`ground_truth` is for horizon {gt.horizon} and discount {gt.discount!r}, the score "
            f"for horizon {horizon} and discount {gamma!r}: they must agree")
    sizes = (model.n_states, model.n_actions, model.n_observations)
    if (gt.n_states, gt.n_actions, gt.n_observations) != sizes:
        raise ModelError(
            f"`ground_truth` is for a model with (S, A, O) = {(gt.n_states, gt.n_actions, gt.n_observations)}"
            f", this model has {sizes}")
    return gt


def score_policy(model: SurvivalModel, policy, horizon: int, *, discount: float = DEFAULT_DISCOUNT,
                 ground_truth: GroundTruth | None = None, tol: float = 1e-10,
                 progress: bool | None = None) -> Score:
    """Score one policy exactly: survival curve, lifetimes, objectives and regrets.

    One forward pass (:func:`~survival_em.mdp.inference.evaluate`: S(t), log P(Ā_T|π),
    T·J_T(π)), one discounted value (:func:`discounted_value`: a sparse solve for a
    stationary policy, T backward steps for a time-varying one), and differences
    with the ground truth:

        regret.expected_log_reward = max_π' T·J_T(π') − T·J_T(π)            ≥ 0
        regret.log_survival        = max_π' log P(Ā_T|π') − log P(Ā_T|π)     ≥ 0
        regret.survival_ratio      = P(Ā_T|π) / max_π' P(Ā_T|π')             ∈ (0, 1]
        regret.discounted_value    = max_π' V_γ(π') − V_γ(π)                 ≥ −2·tol
        regret_uniform.*           = the uniform policy's value − the agent's (< 0: better)
        regret_best_memoryless.*   = the found memoryless policy's value − the agent's

    The optima are over Markov state policies, which include every memoryless
    observation policy, so the regrets against them are ≥ 0 for any agent (up to
    rounding, and the discounted optimum's ``tol``).  ``regret_best_memoryless`` (when
    the ground truth has a ``best_memoryless``, see :func:`with_best_memoryless`) has
    no sign: its reference is the best memoryless policy some search found (a local
    optimum of gradient EM, say), a lower bound on the memoryless optimum, so an agent
    that beats it has a negative regret.

    Parameters
    ----------
    model : SurvivalModel
    policy : Policy or array
        The agent: an observation policy (:func:`q_table_policy`,
        :func:`~survival_em.core.policy.observation_policy`) or any policy of the package.
    horizon : int
        T ≥ 1.
    discount : float
        γ ∈ (0, 1) (default 0.95, the paper's).
    ground_truth : GroundTruth, optional
        Computed once by :func:`ground_truth` for this model, T and γ, so scoring many
        agents does not repeat value iteration and the survival DP; computed here when None.
    tol : float
        Error target of the discounted values (default 1e-10).
    progress : bool, optional
        None (default): a bar when stderr is a terminal, else a line on stderr every 10 s
        while the run lasts, ``score_policy: <stage>: n/N stages (p %), s s``, the stages
        being the ground truth (when computed here), the forward pass and the discounted
        value; False: silent.  The score does not depend on it.

    Returns
    -------
    Score

    Raises
    ------
    HorizonError, PolicyError, ModelError
        A bad horizon or discount, a policy that does not fit, or a ground truth for
        another horizon, discount or model size.

    Notes
    -----
    Cost on the default paper grid with a precomputed ground truth: a forward pass
    of T steps and, for a stationary policy, one BiCGSTAB solve with S unknowns
    (``benchmarks/bench_scoring.py`` times it); without a precomputed ground truth add
    :func:`ground_truth`'s cost.
    """
    horizon = check_horizon(horizon)
    gamma = check_discount(discount, HorizonError)
    pol = as_policy(model, policy)
    check_policy_horizon(pol, horizon)
    if ground_truth is not None:
        gt = _check_ground_truth(model, ground_truth, horizon, gamma)
    with progress_reporter(2 if ground_truth is not None else 3, "score_policy", "stages", progress) as bar:
        if ground_truth is None:
            bar.set_description("score_policy: ground truth")
            gt = _ground_truth(model, horizon, gamma, tol=tol, progress=False)  # a stage of ours
            bar.update(1)
        bar.set_description("score_policy: forward pass")
        ev = evaluate(model, pol, horizon)
        bar.update(1)
        bar.set_description("score_policy: discounted value")
        dv = discounted_value(model, pol, gamma, horizon=horizon if pol.time_varying else None,
                              tol=tol)
        bar.update(1)
    j, log_s, v, v_h = ev.expected_log_reward, ev.log_survival, dv.value, dv.horizon
    return Score(
        horizon=horizon, discount=gamma,
        survival_curve=ev.survival_curve, log_survival_curve=ev.log_survival_curve,
        log_survival=log_s, expected_log_reward=j,
        median_lifetime=ev.median_lifetime, mean_lifetime=ev.mean_lifetime,
        discounted_value=v, discounted_error_bound=dv.error_bound,
        regret=_regret(gt.max_expected_log_reward, gt.max_log_survival,
                       gt.max_discounted_value, None, j, log_s, v, v_h),
        regret_uniform=_regret_vs(gt.uniform, j, log_s, v, v_h),
        regret_best_memoryless=(None if gt.best_memoryless is None
                                else _regret_vs(gt.best_memoryless, j, log_s, v, v_h)),
        ground_truth=gt,
    )


# -- the paper's lifetime statistics -------------------------------------------------------------
