"""Storm as an independent checker: step-bounded model checking of the survival MDP.

The survival problem of a :class:`~survival_em.core.model.SurvivalModel` is a
bounded reachability problem of an MDP with one extra absorbing state
``dead`` (index ``S``): from ``s`` under ``a``

    P⁺(s' | s, a)   = p(s, a) · P(s' | s, a)     for s' < S,
    P⁺(dead | s, a) = 1 − p(s, a),               P⁺(dead | dead, ·) = 1,

so that, with A₁ .. A_T drawn from (s₀, a₀) .. (s_{T−1}, a_{T−1}),

    W₀(s) = max_π P(A₁ = … = A_T = 1 | s₀ = s) = 1 − Pmin_s[F≤T "dead"]
          = Pmax_s[F[T,T] ¬"dead"],
    max_π log P(Ā_T | π) = log Σ_s P(s₀ = s) W₀(s),

which is what :func:`~survival_em.mdp.planning.survival_dp` computes by the
multiplicative DP (``state_log_survival = log W₀``). The value-iteration
analogue is Storm's ``Rmax=? [C≤T]`` on the model's own MDP with the
state-action reward r(s, a) = log p(s, a), equal to
:func:`~survival_em.mdp.planning.value_iteration` with ``horizon=T``.

Observations are ignored: Storm gets the fully observed MDP, as ``survival_dp``
and ``value_iteration`` do.

Storm computes step-bounded properties of MDPs by exactly T rounds of
multiply-and-reduce (``SparseNondeterministicStepBoundedHorizonHelper`` →
``Multiplier::repeatedMultiplyAndReduce``), and ``C≤T`` likewise, with no
convergence test; the min-max solver method of the environment applies to
unbounded properties only, so no environment setting is needed for exact
iteration.  The complement ``1 − Pmin`` has an absolute error of a few ulp of 1,
so its ``log_survival`` agrees with the DP to about ``1e-16·T / Σ_s P(s₀=s) W₀(s)``;
the ``F[T,T]`` form keeps the relative precision (:func:`storm_max_survival`).

``stormpy`` is an optional dependency (the ``test`` and ``bench`` extras); it is
imported inside the functions.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel
from survival_em.formats.drn import (
    DEAD_LABEL,
    INIT_LABEL,
    REWARD_MODEL,
    import_stormpy,
    survival_matrix,
    to_drn,
)

__all__ = [
    "StormResult",
    "StormRewardResult",
    "storm_model",
    "storm_max_survival",
    "storm_expected_log_reward",
]

# Entries per call of SparseMatrixBuilder.add_next_values.
_CHUNK = 1 << 20


class StormResult(NamedTuple):
    """Storm's optimal survival W₀(s) for every state, from :func:`storm_max_survival`.

    log_survival: log Σ_s P(s₀=s) W₀(s) = max_π log P(Ā_T | π).
    state_survival: W₀(s) = 1 − Pmin_s[F≤T "dead"] (``method="complement"``) or
        Pmax_s[F[T,T] ¬"dead"] (``method="direct"``), shape (S,) (the dead state dropped).
    build_seconds: wall time to build the Storm model (components or DRN parse).
    check_seconds: wall time of ``stormpy.model_checking``.
    """

    log_survival: float
    state_survival: np.ndarray
    build_seconds: float
    check_seconds: float


class StormRewardResult(NamedTuple):
    """Storm's ``Rmax=? [C≤T]`` with the reward r(s, a) = log p(s, a).

    value: Σ_s P(s₀=s) V₀(s) = max_π T·J_T(π).
    state_values: V₀(s) = max_π E_π[Σ_{t<T} r(sₜ, aₜ) | s₀ = s], shape (S,).
    build_seconds: wall time to build the Storm model.
    check_seconds: wall time of ``stormpy.model_checking``.
    """

    value: float
    state_values: np.ndarray
    build_seconds: float
    check_seconds: float



def _sparse_matrix(stormpy, matrix: sp.csr_array, group_size: int, n_groups: int):
    """A stormpy ``SparseMatrix`` with row groups ``0, A, 2A, …`` (one per state)."""
    builder = stormpy.datastructures.SparseMatrixBuilder[float](
        rows=matrix.shape[0], columns=matrix.shape[1], entries=matrix.nnz,
        force_dimensions=True, has_custom_row_grouping=True, row_groups=n_groups,
    )
    n_rows, indptr = matrix.shape[0], matrix.indptr
    groups = np.arange(n_groups) * group_size
    # Whole rows at a time, about _CHUNK entries each, so that the Python lists
    # handed to the builder stay small; each chunk brings the row groups it starts.
    cuts = np.unique(np.r_[np.searchsorted(indptr, np.arange(0, matrix.nnz, _CHUNK)), n_rows])
    for r0, r1 in zip(cuts[:-1].tolist(), cuts[1:].tolist(), strict=True):
        k0, k1 = int(indptr[r0]), int(indptr[r1])
        rows = np.repeat(np.arange(r0, r1), np.diff(indptr[r0 : r1 + 1]))
        starts = groups[(groups >= r0) & (groups < r1)]
        builder.add_next_values(rows.tolist(), matrix.indices[k0:k1].tolist(),
                                matrix.data[k0:k1].tolist(), starts.tolist())
    return builder.build()


def storm_model(model: SurvivalModel, *, dead_state: bool = True):
    """Build the stormpy sparse MDP directly from the arrays (no DRN file).

    Parameters
    ----------
    model : SurvivalModel
        Its observations, if any, are ignored.
    dead_state : bool
        True (default): the survival MDP P⁺ of :func:`to_drn`, same numbers,
        states, choices and labels (``init``, ``dead``). False: the model's own
        MDP P (S states, S·A choices, label ``init``) with the state-action
        reward model ``"reward"`` holding r(s, a) = log p(s, a), for
        ``Rmax=? [C≤T]`` (:func:`storm_expected_log_reward`).

    Returns
    -------
    stormpy.models.SparseMdp
    """
    stormpy = import_stormpy()
    models = stormpy.models
    n_s, n_a = model.n_states, model.n_actions
    if dead_state:
        matrix = _sparse_matrix(stormpy, survival_matrix(model), n_a, n_s + 1)
        labeling = models.StateLabeling(n_s + 1)
        labeling.add_label(DEAD_LABEL)
        labeling.add_label_to_state(DEAD_LABEL, n_s)
        rewards = {}
    else:
        matrix = _sparse_matrix(stormpy, model.transition_matrix, n_a, n_s)
        labeling = models.StateLabeling(n_s)
        rewards = {REWARD_MODEL: models.SparseRewardModel[float](
            optional_state_action_reward_vector=model.reward.reshape(-1).tolist())}
    labeling.add_label(INIT_LABEL)
    for s in np.flatnonzero(model.initial > 0).tolist():
        labeling.add_label_to_state(INIT_LABEL, s)
    components = models.SparseModelComponents[float](
        transition_matrix=matrix, state_labeling=labeling, reward_models=rewards)
    return models.SparseMdp[float](components)


def _check_all_states(stormpy, mdp, formula: str) -> tuple[np.ndarray, float]:
    prop = stormpy.parse_properties(formula)[0]
    start = time.perf_counter()
    result = stormpy.model_checking(mdp, prop, only_initial_states=False)
    seconds = time.perf_counter() - start
    return np.asarray(result.get_value_vector(), dtype=np.float64), seconds


def storm_max_survival(model: SurvivalModel, horizon: int, *, method: str = "complement",
                       via: str = "components") -> StormResult:
    """max_π log P(Ā_T | π) by Storm, from the survival MDP P⁺ of :func:`to_drn`.

    ``method="complement"`` (default) checks ``Pmin=? [F≤T "dead"]`` and takes

        W₀(s) = 1 − Pmin_s[F≤T "dead"],   log_survival = log Σ_s P(s₀=s) W₀(s);

    Storm iterates the probabilities of dying,
    x_{k+1}(s) = min_a [1 − p(s,a) + Σ_{s'} p(s,a) P(s'|s,a) x_k(s')], x₀ = 0,
    T times, on the states from which dying within T steps has positive
    probability under every scheduler.  ``method="direct"`` checks
    ``Pmax=? [F[T,T] !"dead"]`` (alive at step T; ``dead`` is absorbing, so
    alive at T means A₁ = … = A_T = 1), which Storm iterates as survival
    probabilities, with no complement.

    Independent of :func:`~survival_em.mdp.planning.survival_dp`, which computes
    ``log W₀`` in log space.

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1, the number of survival draws A₁ .. A_T.
    method : {"complement", "direct"}
        The property checked (above).
    via : {"components", "drn"}
        Build the Storm model with :func:`storm_model` (default, fast) or by
        writing :func:`to_drn` to a temporary file and parsing it with
        ``stormpy.build_model_from_drn``; both give the same matrix.

    Returns
    -------
    StormResult

    Notes
    -----
    Precision: the complement has an absolute error of a few ulp of 1 (about
    1e-16·T), so it matches ``exp(state_log_survival)`` to ~1e-15 absolute but
    ``log_survival`` only to ~1e-16·T / Σ_s P(s₀=s) W₀(s); a survival below
    ~1e-16 is lost (``1 − Pmin`` may then be 0 or a few ulp below 0, and
    ``log_survival`` −inf or nan: nothing is clamped).  ``"direct"`` keeps the
    relative precision, so its logs match the DP to ~1e-16·T absolute, until
    the survival underflows float64 (below ~1e-308), where the log-space DP
    still works.
    """
    horizon = check_horizon(horizon)
    formulas = {
        "complement": f'Pmin=? [F<={horizon} "{DEAD_LABEL}"]',
        "direct": f'Pmax=? [F[{horizon},{horizon}] !"{DEAD_LABEL}"]',
    }
    if method not in formulas:
        raise ValueError(f"`method` is {method!r}: expected 'complement' or 'direct'")
    if via not in ("components", "drn"):
        raise ValueError(f"`via` is {via!r}: expected 'components' or 'drn'")
    stormpy = import_stormpy()
    start = time.perf_counter()
    if via == "components":
        mdp = storm_model(model)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "survival.drn"
            to_drn(model, path)
            mdp = stormpy.build_model_from_drn(str(path))
    build_seconds = time.perf_counter() - start
    values, check_seconds = _check_all_states(stormpy, mdp, formulas[method])
    values = values[: model.n_states]
    state_survival = 1.0 - values if method == "complement" else values
    with np.errstate(divide="ignore", invalid="ignore"):
        log_survival = float(np.log(model.initial @ state_survival))
    return StormResult(
        log_survival=log_survival, state_survival=state_survival,
        build_seconds=build_seconds, check_seconds=check_seconds,
    )


def storm_expected_log_reward(model: SurvivalModel, horizon: int) -> StormRewardResult:
    """max_π T·J_T(π) by Storm: ``R{"reward"}max=? [C≤T]`` with r = log p.

        V₀(s) = max_π E_π[Σ_{t<T} log p(sₜ, aₜ) | s₀ = s],   value = Σ_s P(s₀=s) V₀(s),

    the quantity of :func:`~survival_em.mdp.planning.value_iteration` with
    ``horizon=T``, on the model's own MDP (no dead state; Storm accepts the
    negative rewards for step-bounded cumulative rewards).

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1.

    Returns
    -------
    StormRewardResult
    """
    horizon = check_horizon(horizon)
    stormpy = import_stormpy()
    start = time.perf_counter()
    mdp = storm_model(model, dead_state=False)
    build_seconds = time.perf_counter() - start
    values, check_seconds = _check_all_states(
        stormpy, mdp, f'R{{"{REWARD_MODEL}"}}max=? [C<={horizon}]')
    return StormRewardResult(
        value=float(model.initial @ values), state_values=values,
        build_seconds=build_seconds, check_seconds=check_seconds,
    )
