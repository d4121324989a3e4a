"""Sure death in a survival model: when the RL objective degenerates, and death as a state.

Two ways to write death in a finite model, and both are exact here:

* **death as a state** (the first model most users write, and what
  :func:`~survival_em.formats.drn.to_drn` exports): states D whose survival is 0 under
  every action, usually absorbing. Being in D at time t makes A_{t+1} = 0;
* **death as survival** (the paper's form): no such state, p(s, a) < 1 carries the hazard.

:func:`absorb_death` turns the first form into the second. :func:`rl_objective_reach` says
when sure death makes the paper's RL objective T·J_T = E_π Σ log p equal −inf for *every*
policy, so that it cannot rank policies while log P(Ā_T | π) still does. Derivation of both,
with the exact one-step shift between the encodings: proofs/C13_sure_death.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import ModelError
from survival_em.core.model import SurvivalModel

__all__ = ["DeathReach", "sure_death_states", "rl_objective_reach", "absorb_death",
           "DegenerateObjectiveWarning"]


class DegenerateObjectiveWarning(RuntimeWarning):
    """T·J_T = −inf for every policy (sure death unavoidable): the RL objective ranks nothing."""


class DeathReach(NamedTuple):
    """Where sure death is unavoidable within the horizon.

    degenerate: max_π T·J_T(π) = −inf, i.e. from some start state (P(s₀) > 0) every policy
        reaches a zero-survival (state, action) with positive probability within T draws.
    unavoidable_starts: the start states (P(s₀) > 0) from which it is unavoidable.
    dead_states: the states whose survival is 0 under every action (sure death).
    fatal_pairs: how many (s, a) have survival 0 (reward −inf).
    """

    degenerate: bool
    unavoidable_starts: np.ndarray
    dead_states: np.ndarray
    fatal_pairs: int


def sure_death_states(model: SurvivalModel) -> np.ndarray:
    """The states whose survival is 0 under every action (reward −inf whatever is done)."""
    p = model.survival
    return np.flatnonzero(p == 0) if p.ndim == 1 else np.flatnonzero(np.all(p == 0, axis=1))


def _fatal_pairs(model: SurvivalModel) -> np.ndarray:
    """(S·A,) bool: survival 0 at (s, a), in the stacked row order s·A + a."""
    p = model.survival
    if p.ndim == 1:
        p = np.broadcast_to(p[:, None], (model.n_states, model.n_actions))
    return (p == 0).ravel()


def rl_objective_reach(model: SurvivalModel, horizon: int) -> DeathReach:
    """Whether T·J_T is −inf for every policy: a boolean backward recursion, no arithmetic.

        U_T(s) = False,
        U_t(s) = ∀a: p(s,a) = 0  or  ∃s' with P(s'|s,a) > 0 and U_{t+1}(s'),

    U_t(s): every policy from s at time t meets a zero-survival pair before T with positive
    probability, i.e. max_π E_π[Σ_{k≥t} log p | s_t = s] = −inf (a finite value needs a policy
    whose every trajectory keeps p > 0). Then max_π T·J_T = −inf iff U_0(s) for some s with
    P(s₀ = s) > 0. The same support recursion is the one value iteration performs on −inf
    (proofs/recursions.md §8); this one is independent of it and cheap (one sparse product of
    a 0/1 vector per step, stopping once U stops changing).
    """
    horizon = check_horizon(horizon)
    fatal = _fatal_pairs(model)
    dead = sure_death_states(model)
    n_s, n_a = model.n_states, model.n_actions
    unavoidable = np.zeros(n_s, dtype=bool)
    if fatal.any():
        # |P| with its pattern only: a successor counts when its probability is > 0.
        pattern = model.transition_matrix
        pattern = sp.csr_array(((pattern.data > 0).astype(np.float64), pattern.indices,
                                pattern.indptr), shape=pattern.shape)
        for _ in range(horizon):
            bad = fatal | (pattern @ unavoidable.astype(np.float64) > 0)
            new = bad.reshape(n_s, n_a).all(axis=1)
            if np.array_equal(new, unavoidable):
                break
            unavoidable = new
    starts = np.flatnonzero(unavoidable & (model.initial > 0))
    return DeathReach(bool(starts.size), starts, dead, int(fatal.sum()))


def absorb_death(model: SurvivalModel, dead_states=None) -> SurvivalModel:
    """The same survival problem with its dead states removed and their hazard in p.

    With D the dead states (survival 0 under every action) and L the others, the new model on
    L (states renumbered in order, labels kept) has

        p'(s, a)      = p(s, a) · P(L | s, a),
        P'(s' | s, a) = P(s' | s, a) / P(L | s, a)      (s' ∈ L: the next state given survival),

    and a row with P(L | s, a) = 0 (certain entry into D) gets p' = 0 and a self-loop, which
    no survival quantity reads. Under every policy (its rows on L), with α'_t(s) =
    P'(A'_1..A'_t = 1, s_t = s) the new model's unnormalised filter:

        S'(t)     = P(A_1 = … = A_t = 1, s_t ∈ L)          (death is charged on entry),
        S(t + 1)  = Σ_s α'_t(s) Σ_a π_t(a|s) p(s, a)       (the old model, one draw later),

    so S(t + 1) ≤ S'(t) ≤ S(t), and S(t + 1) = S'(t) exactly when p = 1 on L (all hazard is
    entry into D): the one-step shift. T·J_T, −inf in the old model whenever D is reachable,
    is finite in the new one where p' > 0. Derivation: proofs/C13_sure_death.md.

    Parameters
    ----------
    model : SurvivalModel
    dead_states : sequence of int, optional
        The states to remove; each must have survival 0 under every action. Default: all of
        :func:`sure_death_states`.

    Raises
    ------
    ModelError
        A state that is not dead, out of range or repeated; no state left; initial mass on D
        (nothing is renormalised: start the model in L).
    """
    all_dead = sure_death_states(model)
    n_s, n_a = model.n_states, model.n_actions
    if dead_states is None:
        dead = all_dead
    else:
        dead = np.asarray(dead_states)
        if dead.ndim != 1 or not (dead.size == 0 or np.issubdtype(dead.dtype, np.integer)):
            raise ModelError(f"`dead_states` is {dead_states!r}: expected a sequence of state "
                             "indices")
        for k, s in enumerate(dead.tolist()):
            if not 0 <= s < n_s:
                raise ModelError(f"`dead_states[{k}]` is {s}: expected a state in 0 … {n_s - 1}")
            if s not in set(all_dead.tolist()):
                p = model.survival[s]
                raise ModelError(f"`dead_states[{k}]` is state {s}, whose survival is "
                                 f"{np.asarray(p).tolist()}: a dead state has survival 0 under "
                                 "every action")
        if np.unique(dead).size != dead.size:
            raise ModelError(f"`dead_states` repeats a state: {dead.tolist()}")
        dead = np.sort(dead)
    is_dead = np.zeros(n_s, dtype=bool)
    is_dead[dead] = True
    live = np.flatnonzero(~is_dead)
    if live.size == 0:
        raise ModelError("`dead_states`: every state is dead; nothing is left to survive in")
    if np.any(model.initial[dead] > 0):
        s = int(dead[np.argmax(model.initial[dead] > 0)])
        raise ModelError(f"`initial[{s}]` is {float(model.initial[s])!r} on dead state {s}: "
                         "start the model on live states (nothing is renormalised)")
    new_index = np.full(n_s, -1)
    new_index[live] = np.arange(live.size)
    mat = model.transition_matrix.tocsr()
    rows = np.repeat(np.arange(mat.shape[0]), np.diff(mat.indptr))
    keep = ~is_dead[mat.indices]
    row_live = np.bincount(rows[keep], weights=mat.data[keep], minlength=mat.shape[0])
    row_live = row_live.reshape(n_s, n_a)[live]  # P(L | s, a) on live s
    sub = sp.csr_array((mat.data[keep], new_index[mat.indices[keep]], np.r_[0, np.cumsum(
        np.bincount(rows[keep], minlength=mat.shape[0]))]), shape=(mat.shape[0], live.size))
    sub = sub[(live[:, None] * n_a + np.arange(n_a)).ravel()]
    flat_live = row_live.ravel()
    certain = flat_live == 0
    scale = np.where(certain, 1.0, flat_live)
    sub = sp.csr_array(sp.diags_array(1.0 / scale) @ sub)
    if certain.any():  # certain entry into D: p' = 0 and a self-loop nobody reads
        loops = np.flatnonzero(certain)
        sub = sub + sp.csr_array((np.ones(loops.size), (loops, loops // n_a)),
                                 shape=sub.shape)
    p = model.survival
    p = np.broadcast_to(p[:, None], (n_s, n_a)) if p.ndim == 1 else p
    survival = p[live] * np.where(certain, 0.0, flat_live).reshape(live.size, n_a)
    obs = model.observations
    labels = model.state_labels
    meta = dict(model.metadata)
    meta["absorbed_dead_states"] = dead.tolist()
    return SurvivalModel(sub, survival, model.initial[live],
                         None if obs is None else obs[live],
                         state_labels=None if labels is None else labels[live],
                         action_labels=model.action_labels,
                         observation_labels=model.observation_labels, metadata=meta)
