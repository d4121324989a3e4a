"""Ground truths to score agents against, computed once per model and horizon.

:func:`ground_truth` gives the MDP optimum (finite-horizon value iteration), the
survival-DP optimum, the discounted optimum and the uniform random policy, each a
:class:`Reference` (its policy, exact values and survival curve); :func:`with_best_memoryless`
adds the best memoryless observation policy *found* by some search, recorded with how it
was found: a lower bound on the memoryless class's optimum, so regret against it can be
negative.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core.checks import check_discount, check_horizon
from survival_em.core.errors import HorizonError, ModelError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    deterministic_policy,
    observation_policy,
    uniform_policy,
)
from survival_em.core.progress import progress as _reporter
from survival_em.mdp.discounted import (
    DEFAULT_DISCOUNT,
    discounted_optimum,
    discounted_value,
)
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration

__all__ = [
    "GroundTruth",
    "Reference",
    "ground_truth",
    "with_best_memoryless",
]

class Reference(NamedTuple):
    """A reference policy and its exact values over the horizon T.

    policy: the policy (None where it is not stored).
    expected_log_reward: T·J_T(π) = E_π[Σ_{t<T} log p(s_t, a_t)].
    log_survival: log P(Ā_T | π) = log S(T).
    survival_curve: S(t), t = 0 .. T.
    log_survival_curve: log S(t), t = 0 .. T.
    median_lifetime: smallest m with S(m+1) ≤ 1/2 (None when S(T) > 1/2).
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t).
    discounted_value: E_π[Σ_t γᵗ log p(s_t, a_t)]: the infinite sum for a stationary
        policy, the sum over t < T for a time-varying one (``discounted_horizon``).
    discounted_error_bound: bound on the error of ``discounted_value``.
    discounted_horizon: None (infinite sum) or T.
    """

    policy: Policy | None
    expected_log_reward: float
    log_survival: float
    survival_curve: np.ndarray
    log_survival_curve: np.ndarray
    median_lifetime: int | None
    mean_lifetime: float
    discounted_value: float
    discounted_error_bound: float
    discounted_horizon: int | None

    def __repr__(self) -> str:
        from survival_em.core.display import table

        disc = ("infinite horizon" if self.discounted_horizon is None
                else f"truncated at T = {self.discounted_horizon}")
        return table("Reference", [
            ("expected_log_reward T·J_T", self.expected_log_reward),
            ("log_survival       log P(Ā_T)", self.log_survival),
            ("median_lifetime", self.median_lifetime),
            ("mean_lifetime", self.mean_lifetime),
            (f"discounted_value ({disc})", self.discounted_value),
            ("policy", self.policy),
        ])


class GroundTruth(NamedTuple):
    """The optima and baselines an agent is scored against (:func:`ground_truth`).

    horizon, discount: T and γ.
    n_states, n_actions, n_observations: the model's sizes (checked when reused).
    max_expected_log_reward: max_π T·J_T(π) (finite-horizon value iteration).
    max_log_survival: max_π log P(Ā_T | π) (the survival DP).
    max_discounted_value: max_π E_π[Σ_{t≥0} γᵗ log p] (:func:`~survival_em.mdp.discounted.
        discounted_optimum`: modified policy iteration, certified by its Bellman residual).
    max_discounted_error_bound: its error bound ‖TV − V‖_∞ / (1 − γ) ≤ ``tol``.
    state_values: V₀(s) = max_π E_π[Σ_{t<T} log p | s₀ = s] (finite-horizon VI), shape (S,).
    state_log_survival: max_π log P(A₁ = … = A_T = 1 | s₀ = s) (survival DP), shape (S,).
    discounted_state_values: V*(s), the discounted optimum per state, shape (S,).
    value_iteration: the finite-horizon VI policy (T, S) and its values.
    survival_dp: the survival-DP policy (T, S) and its values.
    discounted_value_iteration: the discounted optimum's greedy policy (S,) and its values
        (its ``discounted_value`` is the exact value of that greedy policy).
    uniform: the uniformly random policy and its values.
    best_memoryless: the best stationary memoryless observation policy π(a|o) *found* and
        its exact values, or None (:func:`with_best_memoryless`).  There is no exact
        optimiser over that class for large POMDPs (A^O deterministic policies, and the
        optimum may be stochastic), so this is the best policy some search found, how is
        in ``best_memoryless_method``: its values are lower bounds on the class's optima,
        and a memoryless agent may beat it (a negative regret).  It is one policy, so its
        T·J_T and log P(Ā_T) need not both be the class's best.
    best_memoryless_method: how ``best_memoryless`` was found, in words (e.g. "gradient EM,
        20 iterations from uniform"); None when ``best_memoryless`` is None.
    best_memoryless_certificate: what the search certified, as a JSON-ready dict (e.g. from
        :func:`survival_em.pomdp.memoryless_opt.optimise_memoryless`: the objective, its value,
        the KKT residual and gtol, converged), or None.
    """

    horizon: int
    discount: float
    n_states: int
    n_actions: int
    n_observations: int
    max_expected_log_reward: float
    max_log_survival: float
    max_discounted_value: float
    max_discounted_error_bound: float
    state_values: np.ndarray
    state_log_survival: np.ndarray
    discounted_state_values: np.ndarray
    value_iteration: Reference
    survival_dp: Reference
    discounted_value_iteration: Reference
    uniform: Reference
    best_memoryless: Reference | None = None
    best_memoryless_method: str | None = None
    best_memoryless_certificate: dict | None = None

    def __repr__(self) -> str:
        from survival_em.core.display import table

        refs = [("value iteration", self.value_iteration), ("survival DP", self.survival_dp),
                ("discounted VI", self.discounted_value_iteration), ("uniform", self.uniform)]
        if self.best_memoryless is not None:
            refs.append(("best memoryless found", self.best_memoryless))

        def disc(ref):
            return "∞" if ref.discounted_horizon is None else f"t < {ref.discounted_horizon}"

        rows = [("optimum", self.max_expected_log_reward, self.max_log_survival,
                 self.max_discounted_value, "∞")]
        rows += [(name, r.expected_log_reward, r.log_survival, r.discounted_value, disc(r))
                 for name, r in refs]
        title = (f"GroundTruth: T = {self.horizon}, γ = {self.discount}, S = {self.n_states}, "
                 f"A = {self.n_actions}, O = {self.n_observations}\n"
                 "  discounted = Σ_t γᵗ log p: infinite-horizon (t ≥ 0, '∞') or truncated at T "
                 "('t < T', the time-varying policies)")
        return table(title, rows, header=("policy", "T·J_T", "log P(Ā_T)", "discounted",
                                          "sum over"))


def _reference(model: SurvivalModel, policy: Policy, horizon: int, gamma: float, tol: float,
               guess: np.ndarray | None = None) -> Reference:
    ev = evaluate(model, policy, horizon)
    dv = discounted_value(model, policy, gamma, horizon=horizon if policy.time_varying else None,
                          tol=tol, guess=guess)
    return Reference(policy, ev.expected_log_reward, ev.log_survival,
                     ev.survival_curve, ev.log_survival_curve, ev.median_lifetime,
                     ev.mean_lifetime, dv.value, dv.error_bound, dv.horizon)


def _as_memoryless(model: SurvivalModel, policy, name: str) -> Policy:
    """Validate a stationary memoryless observation policy; errors name ``name``.

    Accepts a :class:`Policy` with ``over == "observation"`` and a stationary table, an
    (O, A) array of probabilities or an (O,) array of integer actions (for a fully
    observed model O = S and o = s).
    """
    n_obs, n_act = model.n_observations, model.n_actions
    if isinstance(policy, Policy):
        if policy.over != "observation":
            raise PolicyError(f"`{name}` is a policy over {policy.over}s: expected an observation "
                              "policy π(a|o) (observation_policy, or an (O, A) / (O,) array)")
        if policy.time_varying:
            raise PolicyError(f"`{name}` is time-varying over T={policy.horizon} steps: expected a "
                              "stationary memoryless policy, (O, A) or (O,)")
        table = policy.table
    else:
        table = np.asarray(policy)
    integer = np.issubdtype(table.dtype, np.integer)
    if table.dtype == bool or not np.issubdtype(table.dtype, np.number) or np.iscomplexobj(table):
        raise PolicyError(f"`{name}` has dtype {table.dtype}: expected float probabilities (O, A) "
                          "or integer actions (O,)")
    if table.shape != ((n_obs,) if integer else (n_obs, n_act)):
        raise PolicyError(f"`{name}` has shape {table.shape} and dtype {table.dtype}: expected "
                          f"({n_obs}, {n_act}) probabilities or ({n_obs},) integer actions")
    try:
        if integer:
            return deterministic_policy(model, table, over="observation")
        return observation_policy(model, table)
    except PolicyError as exc:  # the value checks: name the argument as the caller knows it
        message = str(exc)
        for inner in ("`policy", "`actions"):
            if message.startswith(inner):
                raise PolicyError(f"`{name}" + message[len(inner):]) from None
        raise PolicyError(f"`{name}`: {message}") from None


def with_best_memoryless(gt: GroundTruth, model: SurvivalModel, policy, *, tol: float = 1e-10,
                         found_by: str, certificate: dict | None = None) -> GroundTruth:
    """``gt`` with ``best_memoryless`` set to ``policy`` and its exact values (pure: a new tuple).

    The reference is whatever stationary memoryless policy the caller *found*, e.g.
    ``survival_em.pomdp.gradient_em.gradient_em(model, T, K).policy`` (a local optimum of T·J_T over
    softmax memoryless policies) or, for tiny POMDPs, a maximiser of
    :func:`survival_em.pomdp.memoryless.best_deterministic_memoryless` (exact over the A^O
    deterministic policies, not over the stochastic ones).  No optimality is checked or
    claimed: its values are lower bounds on max over memoryless π of T·J_T(π) (and of
    log P(Ā_T | π)), so a memoryless agent can score a negative regret against it.  The
    values are those of :func:`~survival_em.mdp.inference.evaluate` and :func:`discounted_value`,
    the same recursions :func:`score_policy` runs, so the policy scored against itself (with
    the same ``tol``) has regret exactly 0.

    Parameters
    ----------
    gt : GroundTruth
        From :func:`ground_truth` for ``model``.
    model : SurvivalModel
    policy : Policy or array
        A stationary observation policy: a :class:`Policy` with ``over="observation"``, an
        (O, A) float array π(a|o) or an (O,) integer array a = d(o).  For a fully observed
        model O = S, o = s: memoryless policies are then the stationary Markov ones.
    tol : float
        Error target of its discounted value (default 1e-10; use :func:`score_policy`'s).
    found_by : str
        How the policy was found, stored as ``best_memoryless_method`` (required: a reader
        must be able to tell a local optimum from an exhaustive one).
    certificate : dict, optional
        What the search certified (JSON-ready: str keys; str, bool, int, float or None
        values), stored as ``best_memoryless_certificate``.

    Raises
    ------
    PolicyError
        ``policy`` is a state policy, time-varying, of the wrong shape or dtype, or not a
        distribution (the message names `policy`); ``found_by`` is not a non-empty string;
        ``gt`` is not a GroundTruth.
    ModelError
        ``gt`` is for a model of other sizes.
    """
    if not isinstance(gt, GroundTruth):
        raise PolicyError(f"`gt` is a {type(gt).__name__}: expected a GroundTruth")
    sizes = (model.n_states, model.n_actions, model.n_observations)
    if (gt.n_states, gt.n_actions, gt.n_observations) != sizes:
        raise ModelError(f"`gt` is for a model with (S, A, O) = "
                         f"{(gt.n_states, gt.n_actions, gt.n_observations)}, this model has {sizes}")
    if not isinstance(found_by, str) or not found_by.strip():
        raise PolicyError(f"`found_by` is {found_by!r}: expected a non-empty description of the search")
    if certificate is not None and not (isinstance(certificate, dict) and all(
            isinstance(k, str) and (v is None or isinstance(v, str | bool | int | float))
            for k, v in certificate.items())):
        raise PolicyError(f"`certificate` is {certificate!r}: expected a dict of str keys and "
                          "str / bool / int / float / None values")
    pol = _as_memoryless(model, policy, "policy")
    ref = _reference(model, pol, gt.horizon, gt.discount, tol)
    return gt._replace(best_memoryless=ref, best_memoryless_method=found_by,
                       best_memoryless_certificate=None if certificate is None else dict(certificate))


def ground_truth(model: SurvivalModel, horizon: int, discount: float = DEFAULT_DISCOUNT, *,
                 tol: float = 1e-10, best_memoryless=None,
                 best_memoryless_method: str | None = None,
                 progress: bool | None = None) -> GroundTruth:
    """Compute once the optima and baselines that :func:`score_policy` compares with.

    * ``value_iteration(model, horizon)``: max T·J_T and its (T, S) policy;
    * ``survival_dp(model, horizon)``: max log P(Ā_T) and its (T, S) policy;
    * ``discounted_optimum(model, γ, tol=tol)``: the discounted optimum (modified policy
      iteration, certified to ``tol`` by its Bellman residual) and its greedy (S,) policy;
    * the uniform random policy;
    * optionally a memoryless observation policy found by the caller (see
      :func:`with_best_memoryless`; not an optimum: a lower bound on the class's).

    Each policy is evaluated exactly (:func:`~survival_em.mdp.inference.evaluate` and
    :func:`discounted_value`; a deterministic policy is read as its actions, and when it
    reaches few states only their rows are read).  Cost: 2T backward sweeps,
    the discounted optimum (a few dozen hard backups and some hundreds of sweeps over the
    chosen rows), four forward passes of T steps, two finite discounted sums over the chosen
    rows and one iterative solve (the uniform policy); ``benchmarks/bench_groundtruth.py``
    times it on the paper grid.

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1.
    discount : float
        γ ∈ (0, 1) (default 0.95).
    tol : float
        Error target of the discounted optimum and of the discounted values.
    best_memoryless : Policy or array, optional
        A stationary observation policy (a :class:`Policy` with ``over="observation"``, an
        (O, A) probability or (O,) action array) stored, with its exact values, as
        ``best_memoryless``; validated before any planning.
    best_memoryless_method : str, optional
        How it was found (default "supplied to ground_truth; search not recorded").
    progress : bool, optional
        None (default): a bar over the stages (the three optima, then each policy's exact
        evaluation) when stderr is a terminal, else a line on stderr every 10 s while the run
        lasts, ``ground_truth: <stage>: k/n stages (p %), s s``; False: silent. The result does
        not depend on it.

    Raises
    ------
    PolicyError
        ``best_memoryless`` is not a stationary observation policy of this model (the
        message names `best_memoryless`), or ``best_memoryless_method`` comes without it.
    """
    horizon = check_horizon(horizon)
    gamma = check_discount(discount, HorizonError)
    if best_memoryless is None and best_memoryless_method is not None:
        raise PolicyError("`best_memoryless_method` is given without `best_memoryless`")
    memoryless = None if best_memoryless is None else _as_memoryless(model, best_memoryless,
                                                                      "best_memoryless")
    # The fully observed optima: the reference an agent that sees the state can reach (on the
    # paper grid every reachable belief is a point mass, so they are the POMDP's too: Q6).
    observed = model.fully_observed()
    stages = 7 + (memoryless is not None)
    with _reporter(stages, "ground_truth", "stages", progress) as bar:
        def stage(name, compute):
            bar.set_description(f"ground_truth: {name}")
            out = compute()
            bar.update(1)
            return out

        vi = stage("value iteration", lambda: value_iteration(observed, horizon))
        dp = stage("survival DP", lambda: survival_dp(observed, horizon))
        vd = stage("discounted optimum", lambda: discounted_optimum(observed, gamma, tol=tol))
        refs = {
            "value_iteration": stage("VI policy", lambda: _reference(
                model, vi.policy, horizon, gamma, tol)),
            "survival_dp": stage("DP policy", lambda: _reference(
                model, dp.policy, horizon, gamma, tol)),
            "discounted_value_iteration": stage("discounted policy", lambda: _reference(
                model, vd.policy, horizon, gamma, tol, guess=vd.state_values)),
            "uniform": stage("uniform policy", lambda: _reference(
                model, uniform_policy(model), horizon, gamma, tol)),
            "best_memoryless": None if memoryless is None else stage(
                "best memoryless", lambda: _reference(model, memoryless, horizon, gamma, tol)),
        }
    return GroundTruth(
        horizon=horizon, discount=gamma, n_states=model.n_states, n_actions=model.n_actions,
        n_observations=model.n_observations,
        max_expected_log_reward=vi.value, max_log_survival=dp.log_survival,
        max_discounted_value=vd.value, max_discounted_error_bound=vd.error_bound,
        state_values=vi.state_values, state_log_survival=dp.state_log_survival,
        discounted_state_values=vd.state_values,
        **refs,
        best_memoryless_method=None if memoryless is None else (
            best_memoryless_method or "supplied to ground_truth; search not recorded"),
    )


_ground_truth = ground_truth  # score_policy's keyword shadows the name


# -- scores --------------------------------------------------------------------------------------
