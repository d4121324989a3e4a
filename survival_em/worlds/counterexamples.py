"""Small exact counterexamples to claims C9 and C11, and the sweep that looks for C11 ones.

* **C11** — soft-Bellman EM (Algorithm 1 with Q restricted to Markov π_Q) raises
  the bound −F = T·J_T(π^{k+1}) at every iteration (the paper proves this), but
  **not** log P(Ā_T | π^k): :func:`c11_counterexample` is a 3-state model where
  log P(Ā_T | π^k) falls at every iteration from the uniform π⁰.
* **C9** — max_π T·J_T(π) ≤ log P(Ā_T | π_VI) ≤ max_π log P(Ā_T | π), and the
  second inequality can be strict: :func:`c9_gap_example` has a gap of
  log 1.1 ≈ 0.0953 nats.

Both rest on Jensen's inequality for the concave log (proofs/C8_jensen_gap.md): the
bound scores an action by E[log Π p], the survival probability by log E[Π p],
and a gamble with a high-variance product Π p can win the second and lose the
first against a safe action with a constant product.

:func:`search_c11` is the seeded sweep over random models (reusable, and used
by the tests with a seed range known to find one).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal, NamedTuple

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, as_policy, uniform_policy
from survival_em.mdp.em import run_em
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.worlds.random_models import random_model, random_policy

__all__ = [
    "C11Counterexample",
    "C9GapExample",
    "c11_counterexample",
    "c9_gap_example",
    "DegenerateExample",
    "degenerate_example",
    "first_survival_decrease",
    "search_c11",
]


class C11Counterexample(NamedTuple):
    """A run of soft-Bellman EM in which log P(Ā_T | π) decreases.

    model: the survival MDP.
    horizon: T.
    iterations: K, the EM iterations to run (``run_em(model, T, K)``) to see it.
    k: the iteration with log P(Ā_T | π^{k+1}) < log P(Ā_T | π^k); π⁰ is the
        initial policy and π^{k+1} = ``history[k]``'s policy (so k = 0 is the
        very first M-step).
    log_survival_before: log P(Ā_T | π^k).
    log_survival_after: log P(Ā_T | π^{k+1}).
    initial_policy: π⁰; None means the uniform policy (``run_em``'s default).
    seed: the seed :func:`search_c11` drew the model from; None for a hand-built one.
    """

    model: SurvivalModel
    horizon: int
    iterations: int
    k: int
    log_survival_before: float
    log_survival_after: float
    initial_policy: Policy | None = None
    seed: int | None = None

    @property
    def decrease(self) -> float:
        """log P(Ā_T | π^k) − log P(Ā_T | π^{k+1}) > 0, in nats."""
        return self.log_survival_before - self.log_survival_after


class C9GapExample(NamedTuple):
    """A model where the T·J_T-optimal (VI) policy is strictly worse in survival.

    model: the survival MDP.
    horizon: T.
    max_expected_log_reward: max_π T·J_T(π) (``value_iteration(model, T).value``).
    vi_log_survival: log P(Ā_T | π_VI).
    optimal_log_survival: max_π log P(Ā_T | π) (``survival_dp(model, T).log_survival``).
    """

    model: SurvivalModel
    horizon: int
    max_expected_log_reward: float
    vi_log_survival: float
    optimal_log_survival: float

    @property
    def gap(self) -> float:
        """log P(Ā_T | π_DP) − log P(Ā_T | π_VI) ≥ 0, in nats."""
        return self.optimal_log_survival - self.vi_log_survival


def _safe_or_gamble_model() -> SurvivalModel:
    """Three states, two actions; survival per state.

    ======  =========  ========================================================
    state   p(s)       actions
    ======  =========  ========================================================
    0 home  1          ``safe`` (0) → 1 surely; ``gamble`` (1) → 0 or 2, ½ each
    1 safe  0.5        absorbing under both actions
    2 trap  0.1        absorbing under both actions
    ======  =========  ========================================================

    s₀ = home. With T = 2 only a₀ at home matters (A₁ depends on s₀ = home,
    p = 1; A₂ on s₁; the action at t = 1 changes nothing before the horizon):

    ==========  ===============================  ===================================
    a₀          P(Ā₂ | a₀) = E[p(s₁)]            E[log p(s₁)] (T·J₂ of that choice)
    ==========  ===============================  ===================================
    safe        0.5                              log 0.5       = −0.6931
    gamble      ½·1 + ½·0.1 = 0.55               ½ log 0.1     = −1.1513
    ==========  ===============================  ===================================
    """
    safe = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    gamble = np.array([[0.5, 0.0, 0.5], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return SurvivalModel(
        np.stack([safe, gamble]),
        np.array([1.0, 0.5, 0.1]),
        np.array([1.0, 0.0, 0.0]),
        state_labels=["home", "safe", "trap"],
        action_labels=["safe", "gamble"],
        metadata={"name": "safe_or_gamble"},
    )


def c11_counterexample() -> C11Counterexample:
    """Soft-Bellman EM lowers log P(Ā_T | π) at every iteration (claim C11 is false).

    The model (S = 3, A = 2, T = 2, s₀ = home; survival p = 1, 0.5, 0.1 per state)::

        home --safe-->   safe (p = 0.5, absorbing)
        home --gamble--> home (p = 1) or trap (p = 0.1, absorbing), ½ each

    Mechanism. Only the first action matters. The safe action makes the
    product of survival probabilities the constant 0.5; the gamble makes it 1
    or 0.1, mean 0.55 but mean log ½ log 0.1 = −1.151 < log 0.5 = −0.693. The
    survival probability prefers the gamble (0.55 > 0.5); the bound −F = T·J_T,
    which scores E[log Π p], prefers the safe action. The soft-Bellman E-step at
    home is π^{k+1}(a) ∝ π^k(a) exp Ψ(a) with Ψ(safe) = log 0.5,
    Ψ(gamble) = ½ log 0.1 (at t = 1 every Ψ is equal, so π₁ never changes):
    each iteration multiplies the odds safe : gamble by 0.5/√0.1 ≈ 1.581, so

        P(Ā₂ | π^k) = 0.55 − 0.05·π^k(safe | home)

    falls strictly, from 0.525 at the uniform π⁰ (log −0.644357) to 0.519371
    at π¹ (log −0.655136; a decrease of 0.010779 nats) and on towards
    0.5 (log −0.693147), while −F = T·J₂(π^{k+1}) rises from −0.870645 towards
    log 0.5. The posterior E-step instead multiplies the odds by
    P(Ā₂ | safe)/P(Ā₂ | gamble) = 0.5/0.55 and raises log P to log 0.55.

    Returns
    -------
    C11Counterexample
        ``k = 0``: the first M-step already lowers log P(Ā₂ | π); the two log P
        values are computed by :func:`~survival_em.mdp.inference.evaluate`.
    """
    model = _safe_or_gamble_model()
    horizon, iterations = 2, 3
    found = first_survival_decrease(model, horizon, iterations)
    if found is None:  # pragma: no cover - the model is built to give one
        raise RuntimeError("the C11 counterexample no longer shows a decrease")
    return found


def c9_gap_example() -> C9GapExample:
    """The VI policy survives strictly less than the survival-DP policy (C9's gap > 0).

    The same safe-or-gamble model as :func:`c11_counterexample` (S = 3, A = 2,
    T = 2). Value iteration on r = log p compares log 0.5 (safe) with
    ½ log 1 + ½ log 0.1 = −1.151 (gamble) and picks the safe action:
    T·J₂(π_VI) = log P(Ā₂ | π_VI) = log 0.5 (the safe product is constant, so
    the Jensen gap of π_VI is 0). The survival DP compares log 0.5 with
    log E[p] = log 0.55 and gambles. The gap is log(0.55/0.5) = log 1.1 ≈
    0.0953 nats: the VI policy survives two steps with probability 0.5, the
    optimal one with 0.55.
    """
    model = _safe_or_gamble_model()
    horizon = 2
    vi = value_iteration(model, horizon)
    return C9GapExample(
        model=model,
        horizon=horizon,
        max_expected_log_reward=vi.value,
        vi_log_survival=evaluate(model, vi.policy, horizon).log_survival,
        optimal_log_survival=survival_dp(model, horizon).log_survival,
    )


class DegenerateExample(NamedTuple):
    """A model where sure death is unavoidable: T·J_T = −inf for every policy (claim C13).

    model: S = 2 (0 alive, 1 dead: survival 0, absorbing), A = 2.
    horizon: T.
    vi_log_survival: log P(Ā_T | π_VI), π_VI value iteration's policy (every action ties at
        −inf, so it takes action 0 everywhere).
    optimal_log_survival: max_π log P(Ā_T | π) (the survival DP).
    """

    model: SurvivalModel
    horizon: int
    vi_log_survival: float
    optimal_log_survival: float

    @property
    def gap(self) -> float:
        """log P(Ā_T | π_DP) − log P(Ā_T | π_VI) = (T − 1) log(0.9 / 0.5), in nats."""
        return self.optimal_log_survival - self.vi_log_survival


def degenerate_example(horizon: int = 5) -> DegenerateExample:
    """T·J_T = −inf for every policy, yet the policies' survival differs by (T − 1) log 1.8.

    From the live state 0, action 0 enters the dead state 1 with probability 0.5 and action 1
    with 0.1; survival is 1 alive and 0 dead, so every policy reaches the dead state with
    positive probability at t = 1 and, for T ≥ 2, pays log 0 = −inf at the draw A₂: max_π
    T·J_T = −inf and value iteration ties everywhere (action 0). The survival DP picks
    action 1: log P(Ā_T | π) = (T − 1) log 0.9 against (T − 1) log 0.5 for π_VI (death on
    entry is charged at the next draw, hence T − 1). proofs/C13_sure_death.md.
    """
    transitions = np.array([[[0.5, 0.5], [0.0, 1.0]], [[0.9, 0.1], [0.0, 1.0]]])
    model = SurvivalModel(transitions, [1.0, 0.0], [1.0, 0.0],
                          state_labels=["alive", "dead"], action_labels=["risky", "careful"],
                          metadata={"name": "degenerate example"})
    vi = value_iteration(model, horizon)
    return DegenerateExample(model, horizon, evaluate(model, vi.policy, horizon).log_survival,
                             survival_dp(model, horizon).log_survival)


def first_survival_decrease(model: SurvivalModel, horizon: int, iterations: int, *,
                            initial_policy=None, atol: float = 1e-12,
                            rtol: float = 1e-12) -> C11Counterexample | None:
    """The first k with log P(Ā_T | π^{k+1}) < log P(Ā_T | π^k) − (atol + rtol·|log P(Ā_T | π^k)|).

    Runs soft-Bellman EM (:func:`~survival_em.mdp.em.run_em`) for ``iterations``
    iterations from ``initial_policy`` (uniform when None); the step from π⁰
    compares ``evaluate(model, π⁰, T)`` with ``history[0]``.

    Parameters
    ----------
    atol, rtol : float
        A decrease counts only beyond ``atol + rtol·|log P|`` (defaults 1e-12,
        1e-12): rounding in the recursions is far below that for the models here.

    Returns
    -------
    C11Counterexample or None
    """
    pol = uniform_policy(model) if initial_policy is None else as_policy(model, initial_policy)
    before = evaluate(model, pol, horizon).log_survival
    result = run_em(model, horizon, iterations, e_step="soft-bellman", initial_policy=pol,
                    progress=False)
    for record in result.history:
        if record.log_survival < before - (atol + rtol * abs(before)):
            return C11Counterexample(model, horizon, iterations, record.iteration, before,
                                     record.log_survival, initial_policy)
        before = record.log_survival
    return None


def _draw_model(seed: int, n_states: tuple[int, int], n_actions: tuple[int, int],
                horizons: tuple[int, int]) -> tuple[SurvivalModel, int]:
    rng = np.random.default_rng(seed)
    s = int(rng.integers(n_states[0], n_states[1] + 1))
    a = int(rng.integers(n_actions[0], n_actions[1] + 1))
    t = int(rng.integers(horizons[0], horizons[1] + 1))
    flags = {
        "survival_per_action": bool(rng.random() < 0.5),
        "sparse": bool(rng.random() < 0.5),
        "near_deterministic": bool(rng.random() < 0.25),
        "point_initial": bool(rng.random() < 0.25),
    }
    return random_model(rng, s, a, **flags), t


def search_c11(seeds: Iterable[int], *, n_states: tuple[int, int] = (2, 6),
               n_actions: tuple[int, int] = (2, 3), horizons: tuple[int, int] = (2, 8),
               iterations: int = 30, initial: Literal["uniform", "random"] = "uniform",
               atol: float = 1e-12, rtol: float = 1e-12) -> C11Counterexample | None:
    """Seeded sweep for a C11 counterexample; the first one found, or None.

    For each seed, ``numpy.random.default_rng(seed)`` draws S, A and T uniformly
    from the inclusive ranges ``n_states``, ``n_actions``, ``horizons``, then the
    flags of :func:`~survival_em.worlds.random_models.random_model` (survival per
    (s, a) with probability ½, sparse rows ½, near-deterministic rows ¼, a
    point-mass s₀ ¼; survival values in [0.05, 1]) and the model from the same
    generator. Soft-Bellman EM runs ``iterations`` iterations from the uniform
    policy (``initial="uniform"``) or from a random stationary policy with every
    probability > 0 drawn from ``seed`` (``initial="random"``), and
    :func:`first_survival_decrease` looks for a decrease of log P(Ā_T | π^k).

    Returns
    -------
    C11Counterexample or None
        With ``seed`` set, so ``_draw_model`` and the run can be replayed.
    """
    if initial not in ("uniform", "random"):
        raise ValueError(f"`initial` is {initial!r}: expected 'uniform' or 'random'")
    for seed in seeds:
        model, horizon = _draw_model(int(seed), n_states, n_actions, horizons)
        pol = random_policy(int(seed), model) if initial == "random" else None
        found = first_survival_decrease(model, horizon, iterations, initial_policy=pol,
                                        atol=atol, rtol=rtol)
        if found is not None:
            return found._replace(seed=int(seed))
    return None
