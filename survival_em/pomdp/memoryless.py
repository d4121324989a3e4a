"""Ground truth for memoryless observation policies of tiny POMDPs.

* :func:`best_deterministic_memoryless` — the optima of T·J_T and of
  log P(Ā_T) over every deterministic memoryless policy a = d(o) (the A^O
  stationary ones, or the A^(O·T) time-varying ones a = d_t(o)), by
  enumeration.
* :func:`aliased_pomdp` — a committed 3-state POMDP in which a *stochastic*
  memoryless policy beats every deterministic one (the aliased-state
  phenomenon of Singh, Jaakkola & Jordan 1994), and
  :func:`aliased_memoryless_optimum`, its exact optimum over stochastic
  stationary memoryless policies (closed forms, maximised on a dense grid and
  refined).

A memoryless policy acts on states through the observation channel,
π(a | s) = Σ_o P(o | s) π(a | o) (``survival_em.core.policy``), so every policy here
is evaluated by the forward recursions of ``survival_em.mdp.inference``:

    T·J_T(d)      = Σ_t Σ_{s,a} P_d(s_t = s) π_d(a|s) log p(s,a),
    log P(Ā_T|d) = log Σ_{s,a} α_{T−1}(s) π_d(a|s) p(s,a),
    α_{t+1}(s')  = Σ_{s,a} α_t(s) π_d(a|s) p(s,a) P(s'|s,a),   α₀ = P(s₀).

"Memoryless" means stationary unless ``time_varying=True``: with a finite
horizon a time-indexed d_t(o) already has a clock for memory (it solves the
aliased POMDP below deterministically), and with observations that identify
the state it attains the MDP optimum, which a stationary d(o) need not.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, deterministic_policy
from survival_em.mdp.inference import evaluate

__all__ = [
    "MAX_MEMORYLESS_POLICIES",
    "TooManyPolicies",
    "BestMemoryless",
    "AliasedOptimum",
    "n_memoryless_policies",
    "best_deterministic_memoryless",
    "aliased_pomdp",
    "aliased_memoryless_values",
    "aliased_memoryless_optimum",
    "LocalMemoryless",
    "local_search_memoryless",
]

#: Default limit on the number of deterministic memoryless policies enumerated.
MAX_MEMORYLESS_POLICIES = 1 << 20
# Work per chunk of the batched evaluation (policies × S·A × S).
_CHUNK = 1 << 21


class TooManyPolicies(ValueError):
    """The enumeration would exceed its stated limit (A^O or A^(O·T) > ``max_policies``)."""


class BestMemoryless(NamedTuple):
    """Optima over every deterministic memoryless policy a = d(o) (or a = d_t(o)).

    expected_log_reward: max_d T·J_T(d).
    expected_log_reward_policy: a maximiser, an observation :class:`Policy` with
        integer actions ``(O,)`` (``(T, O)`` when time-varying): the
        lexicographically first (in ``table.ravel()`` order) within the tie
        tolerance of the maximum.
    log_survival: max_d log P(Ā_T | d).
    log_survival_policy: a maximiser, chosen the same way.
    n_policies: the number of policies enumerated.
    """

    expected_log_reward: float
    expected_log_reward_policy: Policy
    log_survival: float
    log_survival_policy: Policy
    n_policies: int


def n_memoryless_policies(model: SurvivalModel, horizon: int | None = None, *,
                          time_varying: bool = False) -> int:
    """A^O (stationary) or A^(O·T) (time-varying) as an exact Python integer.

    O is ``model.n_observations`` (S for a fully observed model, o = s).
    """
    exponent = model.n_observations
    if time_varying:
        exponent *= check_horizon(horizon)
    return model.n_actions ** exponent


def _dense_observations(model: SurvivalModel) -> np.ndarray:
    if model.observations is None:
        return np.eye(model.n_states)
    return model.observations.toarray()


def _batched_values(model: SurvivalModel, actions: np.ndarray, horizon: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """T·J_T and log P(Ā_T) of K deterministic observation policies at once.

    ``actions`` is ``(K, T, O)``, or ``(K, O)`` for stationary policies. Dense and entirely
    in log space for the
    survival pass: log α_{t+1}(s') = logsumexp_{s,a}(log α_t(s) + log π_t(a|s) +
    r(s,a) + log P(s'|s,a)), so nothing underflows.
    """
    n_s, n_a = model.n_states, model.n_actions
    obs = _dense_observations(model)  # [s, o]
    trans = model.transition_matrix.toarray()  # [s*A + a, s']
    with np.errstate(divide="ignore"):
        log_trans = np.log(trans)
    reward = model.reward  # [s, a]
    k = actions.shape[0]
    onehot = np.zeros(actions.shape + (n_a,))  # [k, (t,) o, a]
    np.put_along_axis(onehot, actions[..., None].astype(np.intp), 1.0, axis=-1)
    stationary = actions.ndim == 2
    if stationary:
        probs = np.einsum("so,koa->ksa", obs, onehot)  # π(a|s) = Σ_o P(o|s) 1[d(o) = a]
        with np.errstate(divide="ignore"):
            log_probs = np.log(probs)
    dist = np.broadcast_to(model.initial, (k, n_s)).copy()
    log_alpha = np.broadcast_to(model.log_initial, (k, n_s)).copy()
    j_values = np.zeros(k)
    log_s = np.full(k, -np.inf)
    for t in range(horizon):
        if not stationary:
            probs = np.einsum("so,koa->ksa", obs, onehot[:, t])  # π_t(a|s)
            with np.errstate(divide="ignore"):
                log_probs = np.log(probs)
        weights = dist[:, :, None] * probs
        j_values += np.einsum("ksa,sa->k", weights, reward)
        log_w = (log_alpha[:, :, None] + log_probs + reward).reshape(k, n_s * n_a)
        if t + 1 == horizon:
            log_s = logsumexp(log_w, axis=1)
            break
        dist = weights.reshape(k, n_s * n_a) @ trans
        log_alpha = logsumexp(log_w[:, :, None] + log_trans[None], axis=1)
    return j_values, log_s


def best_deterministic_memoryless(
    model: SurvivalModel,
    horizon: int,
    *,
    time_varying: bool = False,
    method: Literal["batched", "evaluate"] = "batched",
    max_policies: int = MAX_MEMORYLESS_POLICIES,
    tie_atol: float = 1e-12,
    tie_rtol: float = 1e-12,
) -> BestMemoryless:
    """max T·J_T and max log P(Ā_T) over all deterministic memoryless policies.

    Parameters
    ----------
    model : SurvivalModel
        A tiny POMDP (a fully observed model reads o = s).
    horizon : int
        T ≥ 1.
    time_varying : bool
        False (default): the A^O stationary policies a = d(o); True: the
        A^(O·T) policies a = d_t(o).
    method : {"batched", "evaluate"}
        "batched" (default): the forward recursions of the module docstring,
        vectorised over chunks of policies (dense arrays; log space for the
        survival pass). "evaluate": :func:`survival_em.evaluate` on each policy
        in turn (slow; the reference the batched pass is tested against).
    max_policies : int
        Refuse with :class:`TooManyPolicies` past this many policies (default
        :data:`MAX_MEMORYLESS_POLICIES` = 2^20).
    tie_atol, tie_rtol : float
        Values within ``tie_atol + tie_rtol·|max|`` of the maximum are ties; the
        lexicographically first policy among them is returned.

    Returns
    -------
    BestMemoryless

    Raises
    ------
    TooManyPolicies
        When A^O (A^(O·T)) exceeds ``max_policies``.
    HorizonError
        ``horizon`` is not an integer ≥ 1.
    """
    horizon = check_horizon(horizon)
    if method not in ("batched", "evaluate"):
        raise ValueError(f"`method` is {method!r}: expected 'batched' or 'evaluate'")
    count = n_memoryless_policies(model, horizon, time_varying=time_varying)
    if count > max_policies:
        kind = "A^(O·T)" if time_varying else "A^O"
        raise TooManyPolicies(
            f"`model` has {kind} = {count} deterministic memoryless policies (A = {model.n_actions}, "
            f"O = {model.n_observations}{f', T = {horizon}' if time_varying else ''}): more than "
            f"`max_policies` = {max_policies}; the enumeration is for tiny POMDPs"
        )
    shape = (horizon, model.n_observations) if time_varying else (model.n_observations,)
    digits = (model.n_actions,) * math.prod(shape)
    j_values, s_values = np.empty(count), np.empty(count)
    if method == "evaluate":
        for i in range(count):
            actions = np.array(np.unravel_index(i, digits)).reshape(shape)
            ev = evaluate(model, deterministic_policy(model, actions, over="observation"), horizon)
            j_values[i], s_values[i] = ev.expected_log_reward, ev.log_survival
    else:
        n_sa = model.n_states * model.n_actions
        chunk = max(1, _CHUNK // (n_sa * model.n_states))
        for start in range(0, count, chunk):
            stop = min(start + chunk, count)
            d = np.stack(np.unravel_index(np.arange(start, stop), digits), axis=-1)
            d = d.reshape((stop - start,) + shape)
            j_values[start:stop], s_values[start:stop] = _batched_values(model, d, horizon)

    def pick(values: np.ndarray) -> tuple[float, Policy]:
        best = float(np.max(values))
        k = int(np.flatnonzero(values >= best - (tie_atol + tie_rtol * abs(best)))[0])
        actions = np.array(np.unravel_index(k, digits)).reshape(shape)
        return best, deterministic_policy(model, actions, over="observation")

    j_best, j_policy = pick(j_values)
    s_best, s_policy = pick(s_values)
    return BestMemoryless(j_best, j_policy, s_best, s_policy, count)


# -- the aliased POMDP ------------------------------------------------------------------

# States: 0 = room X, 1 = room Y (the two look the same: observation 0), 2 = outside G
# (observation 1, absorbing, safe). Actions: 0 = EAST, 1 = WEST. X's door is to the east,
# Y's to the west; walking into a wall leaves the agent in its room.
_ALIASED_TRANSITIONS = (
    # EAST:  X -> G,   Y -> Y,   G -> G
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    # WEST:  X -> X,   Y -> G,   G -> G
    ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
)
_ALIASED_SURVIVAL = (0.9, 0.6, 1.0)
_ALIASED_INITIAL = (0.6, 0.4, 0.0)
_ALIASED_OBSERVATIONS = ((1.0, 0.0), (1.0, 0.0), (0.0, 1.0))


def aliased_pomdp() -> SurvivalModel:
    """Two aliased rooms with their doors on opposite sides (literal arrays).

    ========  =========  ==============  ==============  ===========
    state     p(s)       EAST (a = 0)    WEST (a = 1)    observation
    ========  =========  ==============  ==============  ===========
    0  X      0.9        → G             → X (wall)      0
    1  Y      0.6        → Y (wall)      → G             0
    2  G      1          → G             → G             1
    ========  =========  ==============  ==============  ===========

    P(s₀) = (0.6, 0.4, 0). X and Y emit the same observation, and each needs the
    other action to leave: the deterministic memoryless policies leave one room
    forever, a stochastic π(EAST | o = 0) = x leaves both (geometrically), and a
    history-dependent policy leaves both within two steps (having tried one
    door and still seeing observation 0, it knows its room). With T = 10:

    ================================  =====================  =====================
    policy class                      T·J_T                  log P(Ā_T)
    ================================  =====================  =====================
    deterministic memoryless (4)      −0.8365 (WEST, ·)      −0.6117 (EAST, ·)
    stochastic memoryless (exact)     −0.4925 (x = 0.3468)   −0.4116 (x = 0.4803)
    history-dependent (belief space)  −0.3308                −0.3202
    fully observed (MDP)              −0.2675                −0.2485
    ================================  =====================  =====================

    (:func:`aliased_memoryless_optimum` for the stochastic row; the
    history-dependent optimum goes WEST first and EAST if still inside.)

    References
    ----------
    S. P. Singh, T. Jaakkola, M. I. Jordan, "Learning without state-estimation
    in partially observable Markovian decision processes", ICML 1994.
    """
    return SurvivalModel(
        np.array(_ALIASED_TRANSITIONS),
        np.array(_ALIASED_SURVIVAL),
        np.array(_ALIASED_INITIAL),
        np.array(_ALIASED_OBSERVATIONS),
        state_labels=["X", "Y", "G"],
        action_labels=["EAST", "WEST"],
        observation_labels=["room", "outside"],
        metadata={"name": "aliased-rooms", "builder": "aliased_pomdp"},
    )


class AliasedOptimum(NamedTuple):
    """The exact optimum of :func:`aliased_pomdp` over stochastic stationary memoryless policies.

    The policy is x = π(EAST | o = 0); π(· | o = 1) is irrelevant (G is
    absorbing with p = 1 under both actions), so the policy space is [0, 1].

    expected_log_reward: max_x T·J_T(x); at x = expected_log_reward_east.
    log_survival: max_x log P(Ā_T | x); at x = log_survival_east.
    horizon: T.
    grid_points: the size of the dense grid the maximum was located on.
    """

    expected_log_reward: float
    expected_log_reward_east: float
    log_survival: float
    log_survival_east: float
    horizon: int
    grid_points: int


def aliased_memoryless_values(east, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """T·J_T(x) and log P(Ā_T | x) of :func:`aliased_pomdp` under π(EAST | o = 0) = x, in closed form.

    From room R (p = p_R) the agent leaves with probability e per step
    (e = x in X, e = 1 − x in Y), so with N_R = min(K, T) danger steps,
    K ~ Geometric(e) on {1, 2, …}:

        T·J_T(x)      = P₀(X) log p_X Σ_{t<T} (1−x)^t + P₀(Y) log p_Y Σ_{t<T} x^t,
        P(Ā_T | x)   = P₀(X) S_X(x) + P₀(Y) S_Y(1 − x),
        S_R(e)        = Σ_{k=1}^{T−1} (1−e)^{k−1} e p_R^k + (1−e)^{T−1} p_R^T.

    ``east`` may be an array; both results have its shape.
    """
    horizon = check_horizon(horizon)
    x = np.asarray(east, dtype=np.float64)
    (p_x, p_y, _), (w_x, w_y, _) = _ALIASED_SURVIVAL, _ALIASED_INITIAL
    t = np.arange(horizon).reshape((-1,) + (1,) * x.ndim)
    stay_x, stay_y = 1.0 - x, x  # P(stay one more step) in X, in Y
    j = w_x * math.log(p_x) * np.sum(stay_x**t, axis=0) + w_y * math.log(p_y) * np.sum(stay_y**t, axis=0)

    def survive(stay, p):
        k = np.arange(1, horizon).reshape((-1,) + (1,) * x.ndim)
        leave = np.sum(stay ** (k - 1) * (1.0 - stay) * p**k, axis=0) if horizon > 1 else 0.0
        return leave + stay ** (horizon - 1) * p**horizon

    total = w_x * survive(stay_x, p_x) + w_y * survive(stay_y, p_y)
    return j, np.log(total)


def aliased_memoryless_optimum(horizon: int, *, grid_points: int = 100_001) -> AliasedOptimum:
    """Exact max over x ∈ [0, 1] of both objectives of :func:`aliased_pomdp` (closed forms).

    Both are polynomials in x of degree ≤ T (:func:`aliased_memoryless_values`).
    Each is evaluated on the grid x_i = i/(n−1), i = 0 … n−1 (``grid_points`` = n,
    default 100 001, spacing 1e-5), and the best grid point is refined by Brent's
    method (``scipy.optimize.minimize_scalar``, bounded, xatol 1e-13) on its two
    neighbouring cells; the larger of the grid and refined values is returned.
    T·J_T is concave in x (a negative combination of the convex Σ (1−x)^t and
    Σ x^t), so its local maximum is global; for log P(Ā_T) the tests check on
    the grid that it is unimodal, which makes the refined point global too.
    """
    horizon = check_horizon(horizon)
    if grid_points < 3:
        raise ValueError(f"`grid_points` is {grid_points!r}: expected >= 3")
    grid = np.linspace(0.0, 1.0, grid_points)
    j_grid, s_grid = aliased_memoryless_values(grid, horizon)
    out = []
    for which, values in ((0, j_grid), (1, s_grid)):
        i = int(np.argmax(values))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid_points - 1)]
        res = minimize_scalar(lambda e, w=which: -float(aliased_memoryless_values(e, horizon)[w]),
                              bounds=(lo, hi), method="bounded", options={"xatol": 1e-13})
        if -res.fun > values[i]:
            out += [float(-res.fun), float(res.x)]
        else:
            out += [float(values[i]), float(grid[i])]
    return AliasedOptimum(out[0], out[1], out[2], out[3], horizon, grid_points)


# -- a lower bound where enumeration is out of reach -------------------------------------


class LocalMemoryless(NamedTuple):
    """A deterministic memoryless policy no single-observation change improves.

    value: its exact objective (T·J_T or log P(Ā_T)), a lower bound on the best
        deterministic memoryless value.
    policy: an observation :class:`Policy`, actions ``(O,)``.
    sweeps: sweeps over the observations performed (the last one changed nothing
        unless ``max_sweeps`` was reached).
    evaluations: calls of :func:`survival_em.evaluate`.
    local_optimum: True when the last sweep changed nothing.
    """

    value: float
    policy: Policy
    sweeps: int
    evaluations: int
    local_optimum: bool


def local_search_memoryless(model: SurvivalModel, horizon: int, *,
                            objective: Literal["expected_log_reward", "log_survival"],
                            initial: np.ndarray, observations: np.ndarray | None = None,
                            max_sweeps: int = 20, min_gain: float = 1e-12) -> LocalMemoryless:
    """Coordinate ascent over deterministic stationary memoryless policies (a lower bound).

    Starting from the actions ``initial`` ``(O,)``, for each observation o in
    ``observations`` (default all) in turn, every other action is tried and
    kept when it raises the objective by more than ``min_gain`` (each candidate
    evaluated exactly by :func:`survival_em.evaluate`); sweeps repeat until one
    changes nothing or ``max_sweeps`` is reached. For POMDPs whose A^O
    policies cannot be enumerated; the result is exact for its own policy and
    a lower bound on :func:`best_deterministic_memoryless`.
    """
    horizon = check_horizon(horizon)
    if objective not in ("expected_log_reward", "log_survival"):
        raise ValueError(f"`objective` is {objective!r}: expected 'expected_log_reward' or 'log_survival'")
    actions = np.array(initial, dtype=np.int64)
    if actions.shape != (model.n_observations,):
        raise ValueError(f"`initial` has shape {actions.shape}: expected ({model.n_observations},)")
    obs_list = np.arange(model.n_observations) if observations is None else np.asarray(observations)

    def value(acts) -> float:
        ev = evaluate(model, deterministic_policy(model, acts, over="observation"), horizon)
        return float(getattr(ev, objective))

    best = value(actions)
    evaluations, sweeps, changed = 1, 0, True
    while changed and sweeps < max_sweeps:
        changed = False
        sweeps += 1
        for o in obs_list:
            current = actions[o]
            for a in range(model.n_actions):
                if a == current:
                    continue
                actions[o] = a
                v = value(actions)
                evaluations += 1
                if v > best + min_gain:
                    best, current, changed = v, a, True
            actions[o] = current
    return LocalMemoryless(best, deterministic_policy(model, actions, over="observation"), sweeps,
                           evaluations, not changed)
