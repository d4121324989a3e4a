"""Gymnasium toy-text environments (``env.unwrapped.P``) as survival models.

``P[s][a]`` is Gymnasium's exact table of ``(probability, next_state, reward, terminated)``
(FrozenLake, CliffWalking, Taxi, and any environment that exposes one). The user states which
transitions kill: nothing is guessed from rewards or ``terminated`` flags.

Each transition (s, a) → s' carries a survival probability q(s, a, s') ∈ [0, 1] (0 when
``death`` says so, else ``survival(...)``, default 1). The survival model holds

    p(s, a)         = Σ_{s'} P(s'|s,a) q(s,a,s'),
    P(s' | s, a)    = P(s'|s,a) q(s,a,s') / p(s, a)        (the next state given survival),

which is exact for every survival quantity: dying on the transition and dying after it are
the same event A_{t+1} = 0, and what follows death is never used. A row with p(s, a) = 0 (sure
death) keeps Gymnasium's own P(·|s,a), which no survival quantity reads.
Gymnasium itself is optional (``pip install survival-em[env]``); only ``env.unwrapped.P``,
``observation_space.n`` and ``action_space.n`` are read.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.formats._errors import FormatError

__all__ = ["from_gymnasium", "from_transition_table"]


def _death_test(death) -> Callable:
    if callable(death):
        return death
    if isinstance(death, Collection) and not isinstance(death, str):
        dead = {int(x) for x in death}
        return lambda s, a, s2, r, term: s2 in dead
    raise FormatError(f"`death` is {death!r}: expected a collection of states (entering one is "
                      "death) or a callable (s, a, next_state, reward, terminated) -> bool")


def from_transition_table(table, n_states: int, n_actions: int, *, death,
                          survival: Callable | None = None, initial=None,
                          metadata: dict | None = None,
                          atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """The survival model of a Gymnasium-style table ``table[s][a] = [(prob, s', reward, done)]``.

    Parameters
    ----------
    table : mapping or sequence
        ``table[s][a]``: a list of ``(probability, next_state, reward, terminated)``.
    death : collection of int or callable
        The states whose entry is death, or ``death(s, a, s', reward, terminated) -> bool``.
    survival : callable, optional
        ``survival(s, a, s', reward, terminated)`` ∈ [0, 1] for the transitions that
        ``death`` spares (default 1).
    initial : array (S,), optional
        P(s₀); default uniform over all states (pass the environment's own, e.g.
        ``env.unwrapped.initial_state_distrib``).
    """
    is_dead = _death_test(death)
    trans = np.zeros((n_actions, n_states, n_states))
    alive = np.zeros((n_actions, n_states, n_states))
    for s in range(n_states):
        try:
            row = table[s]
        except (KeyError, IndexError):
            raise FormatError(f"`P[{s}]` is missing (expected {n_states} states)") from None
        for a in range(n_actions):
            try:
                outcomes = row[a]
            except (KeyError, IndexError):
                raise FormatError(f"`P[{s}][{a}]` is missing (expected {n_actions} actions)") from None
            for k, item in enumerate(outcomes):
                try:
                    prob, s2, reward, term = item[:4]
                    s2 = int(s2)
                except (TypeError, ValueError):
                    raise FormatError(f"`P[{s}][{a}][{k}]` is {item!r}: expected "
                                      "(probability, next_state, reward, terminated)") from None
                if not 0 <= s2 < n_states:
                    raise FormatError(f"`P[{s}][{a}][{k}]` goes to state {s2}: expected 0 .. "
                                      f"{n_states - 1}")
                q = 0.0 if is_dead(s, a, s2, reward, term) else (
                    1.0 if survival is None else float(survival(s, a, s2, reward, term)))
                if not 0 <= q <= 1:
                    raise FormatError(f"`survival` of `P[{s}][{a}][{k}]` is {q!r}: expected [0, 1]")
                trans[a, s, s2] += prob
                alive[a, s, s2] += prob * q
    sums = trans.sum(axis=2)
    worst = np.unravel_index(int(np.argmax(np.abs(sums - 1))), sums.shape)
    if abs(sums[worst] - 1) > atol:
        raise FormatError(f"`P[{worst[1]}][{worst[0]}]` sums to {float(sums[worst])!r}, not 1")
    p = alive.sum(axis=2).T                                     # (S, A)
    cond = np.where((p.T > 0)[:, :, None], alive / np.where(p.T > 0, p.T, 1.0)[:, :, None], trans)
    if initial is None:
        initial = np.full(n_states, 1.0 / n_states)
    meta = {"name": "gymnasium", "format": "gymnasium",
            "death": "transitions named by `death` have survival 0; next states are conditioned "
                     "on survival", **(metadata or {})}
    return SurvivalModel(cond, p, initial, metadata=meta, atol=atol)


def from_gymnasium(env, *, death: Collection[int] | Callable, survival: Callable | None = None,
                   initial=None, atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """The survival MDP of a Gymnasium environment with an exact ``P`` table.

    Parameters
    ----------
    env : gymnasium.Env
        With ``env.unwrapped.P`` (toy text: FrozenLake-v1, CliffWalking-v1, Taxi-v3, …) and
        discrete spaces.
    death : collection of int or callable
        Which transitions kill: the states whose entry is death (FrozenLake's holes), or
        ``death(s, a, s', reward, terminated) -> bool`` (CliffWalking: ``reward == -100``).
    survival : callable, optional
        The survival probability of the transitions ``death`` spares (default 1).
    initial : array (S,), optional
        Default: ``env.unwrapped.initial_state_distrib`` when the environment has one (the
        toy-text ones do), else uniform.

    Examples
    --------
    >>> import gymnasium as gym, numpy as np
    >>> env = gym.make("FrozenLake-v1", is_slippery=True)
    >>> desc = env.unwrapped.desc.ravel()
    >>> model = from_gymnasium(env, death=np.flatnonzero(desc == b"H"))
    """
    raw = env.unwrapped
    table = getattr(raw, "P", None)
    if table is None:
        raise FormatError(f"`env` {raw!r} has no `P` table (only toy-text style environments)")
    try:
        n_states, n_actions = int(raw.observation_space.n), int(raw.action_space.n)
    except AttributeError:
        raise FormatError("`env` needs Discrete observation and action spaces") from None
    if initial is None:
        initial = getattr(raw, "initial_state_distrib", None)
    if initial is not None:
        initial = np.asarray(initial, dtype=np.float64)
    spec = getattr(raw, "spec", None)
    name = spec.id if spec is not None else type(raw).__name__
    return from_transition_table(table, n_states, n_actions, death=death, survival=survival,
                                 initial=initial, atol=atol,
                                 metadata={"name": name, "environment": name})
