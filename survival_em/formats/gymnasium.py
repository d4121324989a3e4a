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
death) keeps Gymnasium's own P(·|s,a), which no survival quantity reads. The table is read
entry by entry into sparse arrays (memory linear in its outcomes) and every entry is checked
as :class:`~survival_em.core.model.SurvivalModel` checks its arrays: a probability is a finite
real ``>= 0`` (no bool, string or complex), a next state an integer in ``0 .. S−1``, a
``death`` state one of the environment's, a ``survival`` value a real in [0, 1]; a refusal is a
:class:`~survival_em.formats.FormatError` naming ``P[s][a][k]``.

Labels: the actions are named from the environment when it names them (``action_labels`` or
``get_action_meanings()``), else from :data:`ACTION_NAMES` (the toy-text environments, keyed on
the spec's name), else ``"action 0"``, …; FrozenLake's states are labelled (row, col, tile),
CliffWalking's (row, col), Taxi's (taxi_row, taxi_col, passenger, destination).
Gymnasium itself is optional (``pip install survival-em[env]``); only ``env.unwrapped.P``,
``observation_space.n``, ``action_space.n`` and the attributes above are read.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from numbers import Integral, Real

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.formats._errors import FormatError
from survival_em.formats._validate import stochastic_rows, survival_model

__all__ = ["from_gymnasium", "from_transition_table", "ACTION_NAMES"]

#: The actions of the toy-text environments, by the spec's name (the id without its version):
#: the module constants of ``gymnasium.envs.toy_text`` (``frozen_lake.LEFT = 0``, …) and, for
#: Taxi, which has none, its documented action space (0: south … 5: drop off).
ACTION_NAMES = {
    "FrozenLake": ("LEFT", "DOWN", "RIGHT", "UP"),
    "FrozenLake8x8": ("LEFT", "DOWN", "RIGHT", "UP"),
    "CliffWalking": ("UP", "RIGHT", "DOWN", "LEFT"),
    "CliffWalkingSlippery": ("UP", "RIGHT", "DOWN", "LEFT"),
    "Taxi": ("SOUTH", "NORTH", "EAST", "WEST", "PICKUP", "DROPOFF"),
}


def _is_int(x) -> bool:
    return isinstance(x, Integral | np.integer) and not isinstance(x, bool | np.bool_)


def _is_real(x) -> bool:
    return isinstance(x, Real | np.integer | np.floating) and not isinstance(x, bool | np.bool_)


def _as_probability(x) -> float | None:
    """``x`` as a float when it is a finite real ``>= 0`` (None otherwise: bool, str, NaN, …)."""
    if not _is_real(x):
        return None
    try:
        value = float(x)
    except OverflowError:  # an int beyond float64
        return None
    return value if math.isfinite(value) and value >= 0 else None


def _dead_states(where: str, death, n_states: int) -> set[int]:
    """The states listed in ``death`` (each an integer state index)."""
    if isinstance(death, np.ndarray) and death.dtype == np.bool_:
        raise FormatError(f"{where}: `death` is a boolean array: pass the state indices "
                          "(np.flatnonzero(mask)), not a mask")
    dead = set()
    for x in (death.ravel().tolist() if isinstance(death, np.ndarray) else death):
        if not _is_int(x):
            raise FormatError(f"{where}: `death` holds {x!r}: expected state indices, integers "
                              f"0 .. {n_states - 1}")
        if not 0 <= x < n_states:
            raise FormatError(f"{where}: `death` holds the state {int(x)}: the environment has "
                              f"the states 0 .. {n_states - 1}")
        dead.add(int(x))
    return dead


def _check_length(where: str, name: str, value, n: int, what: str) -> None:
    """Refuse a table (or row) whose length is not the declared count, before iterating it."""
    try:
        length = len(value)
    except TypeError:
        return                                           # no len(): indexed one by one
    if length != n:
        raise FormatError(f"{where}: `{name}` holds {length} {what}: expected {n}")


def _death_rule(where: str, death, n_states: int):
    """(mask of dead states or None, callable or None) from ``death``."""
    if callable(death):
        return None, death
    if isinstance(death, Collection | np.ndarray) and not isinstance(death, str | bytes):
        return _dead_states(where, death, n_states), None
    raise FormatError(f"{where}: `death` is {death!r}: expected a collection of states (entering "
                      "one is death) or a callable (s, a, next_state, reward, terminated) -> bool")


def _outcomes(where: str, table, n_states: int, n_actions: int):
    """Every outcome of the table: (s, a, k, probability, next_state, reward, terminated)."""
    if isinstance(table, str | bytes):
        raise FormatError(f"{where}: `P` is of type {type(table).__name__}: expected a table P[s][a]")
    _check_length(where, "P", table, n_states, "states")
    for s in range(n_states):
        try:
            row = table[s]
        except (KeyError, IndexError, TypeError):
            raise FormatError(f"{where}: `P[{s}]` is missing (expected {n_states} states)") from None
        if isinstance(row, str | bytes):
            raise FormatError(f"{where}: `P[{s}]` is {row!r}: expected the actions' outcomes")
        _check_length(where, f"P[{s}]", row, n_actions, "actions")
        for a in range(n_actions):
            try:
                outcomes = list(row[a])
            except (KeyError, IndexError, TypeError):
                raise FormatError(f"{where}: `P[{s}][{a}]` is missing or not a list of outcomes "
                                  f"(expected {n_actions} actions)") from None
            for k, item in enumerate(outcomes):
                if isinstance(item, str | bytes) or not isinstance(item, tuple | list) or len(item) != 4:
                    raise FormatError(f"{where}: `P[{s}][{a}][{k}]` is {item!r}: expected "
                                      "(probability, next_state, reward, terminated)")
                prob, s2, reward, term = item
                value = _as_probability(prob)
                if value is None:
                    raise FormatError(f"{where}: `P[{s}][{a}][{k}]` has the probability {prob!r}: "
                                      "expected a finite real number >= 0")
                if not _is_int(s2):
                    raise FormatError(f"{where}: `P[{s}][{a}][{k}]` has the next state {s2!r}: "
                                      "expected an integer state index")
                if not 0 <= s2 < n_states:
                    raise FormatError(f"{where}: `P[{s}][{a}][{k}]` goes to state {int(s2)}: "
                                      f"expected 0 .. {n_states - 1}")
                yield s, a, k, value, int(s2), reward, term


def _survival_of(where: str, s: int, a: int, k: int, value) -> float:
    q = _as_probability(value)
    if q is None or q > 1:
        raise FormatError(f"{where}: `survival` of `P[{s}][{a}][{k}]` is {value!r}: expected a "
                          "real number in [0, 1]")
    return q


def _dies(where: str, s: int, a: int, k: int, verdict) -> bool:
    if isinstance(verdict, bool | np.bool_) or (_is_int(verdict) and verdict in (0, 1)):
        return bool(verdict)
    raise FormatError(f"{where}: `death` of `P[{s}][{a}][{k}]` returned {verdict!r}: expected "
                      "True or False")


def _count(where: str, name: str, value) -> int:
    if not _is_int(value) or value < 1:
        raise FormatError(f"{where}: `{name}` is {value!r}: expected an integer >= 1")
    return int(value)


def from_transition_table(table, n_states: int, n_actions: int, *, death,
                          survival: Callable | None = None, initial=None,
                          state_labels=None, action_labels=None,
                          metadata: dict | None = None, atol: float = ROW_SUM_ATOL,
                          where: str = "from_transition_table") -> SurvivalModel:
    """The survival model of a Gymnasium-style table ``table[s][a] = [(prob, s', reward, done)]``.

    Parameters
    ----------
    table : mapping or sequence
        ``table[s][a]``: a list of ``(probability, next_state, reward, terminated)``; an
        outcome listed twice adds up, as in Gymnasium.
    death : collection of int or callable
        The states whose entry is death, or ``death(s, a, s', reward, terminated) -> bool``.
    survival : callable, optional
        ``survival(s, a, s', reward, terminated)`` ∈ [0, 1] for the transitions that
        ``death`` spares (default 1).
    initial : array (S,), optional
        P(s₀); default uniform over all states (pass the environment's own, e.g.
        ``env.unwrapped.initial_state_distrib``).
    state_labels, action_labels : array-like, optional
        Passed to :class:`~survival_em.core.model.SurvivalModel`.
    where : str
        How messages name this table.

    Raises
    ------
    FormatError
        Naming ``P[s][a][k]`` (or ``P[s][a]`` for a row off 1 by more than ``atol``, or the
        argument) and the value, for everything :class:`SurvivalModel` would refuse.
    """
    n_states = _count(where, "n_states", n_states)
    n_actions = _count(where, "n_actions", n_actions)
    dead, rule = _death_rule(where, death, n_states)
    cols = {"s": [], "a": [], "s2": [], "prob": [], "q": []}
    for s, a, k, prob, s2, reward, term in _outcomes(where, table, n_states, n_actions):
        if rule is not None:
            q = 0.0 if _dies(where, s, a, k, rule(s, a, s2, reward, term)) else None
        else:
            q = 0.0 if s2 in dead else None
        if q is None:
            q = 1.0 if survival is None else _survival_of(where, s, a, k,
                                                          survival(s, a, s2, reward, term))
        for key, value in zip(cols, (s, a, s2, prob, q), strict=True):
            cols[key].append(value)
    s, a, s2 = (np.asarray(cols[k], dtype=np.int64) for k in ("s", "a", "s2"))
    prob, q = np.asarray(cols["prob"], dtype=np.float64), np.asarray(cols["q"], dtype=np.float64)
    rows = a * n_states + s                                      # row a·S + s
    sums = np.bincount(rows, weights=prob, minlength=n_actions * n_states)
    stochastic_rows(where, sums, lambda r: f"`P[{r % n_states}][{r // n_states}]`", atol=atol)
    p = np.bincount(rows, weights=prob * q, minlength=n_actions * n_states)
    # P(s'|s,a) q / p(s,a) where p > 0, else Gymnasium's own row (never read: sure death).
    value = np.where(p[rows] > 0, prob * q / np.where(p[rows] > 0, p[rows], 1.0), prob)
    # one stacked (S·A, S) CSR, row s·A + a, as SurvivalModel holds it (duplicates summed)
    stacked = sp.csr_array((value, (s * n_actions + a, s2)), shape=(n_states * n_actions, n_states))
    if initial is None:
        initial = np.full(n_states, 1.0 / n_states)
    meta = {"name": "gymnasium", "format": "gymnasium",
            "death": "transitions named by `death` have survival 0; next states are conditioned "
                     "on survival", **(metadata or {})}
    return survival_model(where, stacked, p.reshape(n_actions, n_states).T, initial,
                          state_labels=state_labels, action_labels=action_labels,
                          metadata=meta, atol=atol)


def _env_action_names(raw, n_actions: int) -> list[str] | None:
    """The environment's own names for its actions, when it gives them."""
    names = getattr(raw, "action_labels", None)
    if names is None and callable(getattr(raw, "get_action_meanings", None)):
        try:
            names = raw.get_action_meanings()
        except Exception:  # noqa: BLE001 - a third-party method; the names are a courtesy
            names = None
    if names is not None and not isinstance(names, str | bytes):
        names = [str(x) for x in names]
        if len(names) == n_actions:
            return names
    return None


def action_labels(raw, n_actions: int) -> list[str]:
    """Names of the actions: the environment's own (``action_labels``,
    ``get_action_meanings()``), else :data:`ACTION_NAMES` by the spec's name, else
    ``"action 0"``, ``"action 1"``, …"""
    names = _env_action_names(raw, n_actions)
    if names is not None:
        return names
    spec = getattr(raw, "spec", None)
    known = ACTION_NAMES.get(getattr(spec, "name", None))
    if known is not None and len(known) == n_actions:
        return list(known)
    return [f"action {a}" for a in range(n_actions)]


def state_labels(raw, n_states: int) -> np.ndarray | None:
    """Structured labels of the toy-text states (None for any other environment):
    FrozenLake (row, col, tile: the map's letter S/F/H/G), CliffWalking (row, col), Taxi
    (taxi_row, taxi_col, passenger, destination) as the environment's ``decode`` gives them."""
    name = getattr(getattr(raw, "spec", None), "name", None)
    idx = np.arange(n_states)
    if name in ("FrozenLake", "FrozenLake8x8"):
        desc = np.asarray(getattr(raw, "desc", None))
        if desc.ndim != 2 or desc.size != n_states:
            return None
        labels = np.zeros(n_states, dtype=[("row", np.int64), ("col", np.int64), ("tile", "U1")])
        labels["row"], labels["col"] = np.divmod(idx, desc.shape[1])
        labels["tile"] = [x.decode("ascii") if isinstance(x, bytes) else str(x)
                          for x in desc.ravel().tolist()]
        return labels
    if name in ("CliffWalking", "CliffWalkingSlippery"):
        shape = tuple(getattr(raw, "shape", ()))
        if len(shape) != 2 or shape[0] * shape[1] != n_states:
            return None
        labels = np.zeros(n_states, dtype=[("row", np.int64), ("col", np.int64)])
        labels["row"], labels["col"] = np.divmod(idx, shape[1])
        return labels
    if name == "Taxi" and callable(getattr(raw, "decode", None)):
        fields = ("taxi_row", "taxi_col", "passenger", "destination")
        labels = np.zeros(n_states, dtype=[(f, np.int64) for f in fields])
        for s in range(n_states):
            labels[s] = tuple(int(x) for x in raw.decode(s))
        return labels
    return None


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

    Returns
    -------
    SurvivalModel
        With ``action_labels`` (:func:`action_labels`), ``state_labels`` for the toy-text
        environments (:func:`state_labels`) and ``metadata["environment"]``, the spec's id.

    Examples
    --------
    >>> import gymnasium as gym, numpy as np
    >>> env = gym.make("FrozenLake-v1", is_slippery=True)
    >>> desc = env.unwrapped.desc.ravel()
    >>> model = from_gymnasium(env, death=np.flatnonzero(desc == b"H"))
    >>> list(model.action_labels)
    ['LEFT', 'DOWN', 'RIGHT', 'UP']
    """
    raw = env.unwrapped
    spec = getattr(raw, "spec", None)
    name = spec.id if spec is not None else type(raw).__name__
    where = f"from_gymnasium({name})"
    table = getattr(raw, "P", None)
    if table is None:
        raise FormatError(f"{where}: `env` {raw!r} has no `P` table (only toy-text style "
                          "environments)")
    try:
        n_states, n_actions = raw.observation_space.n, raw.action_space.n
    except AttributeError:
        raise FormatError(f"{where}: `env` needs Discrete observation and action spaces") from None
    n_states = _count(where, "observation_space.n", n_states)
    n_actions = _count(where, "action_space.n", n_actions)
    if initial is None:
        initial = getattr(raw, "initial_state_distrib", None)
    return from_transition_table(table, n_states, n_actions, death=death, survival=survival,
                                 initial=initial, atol=atol,
                                 state_labels=state_labels(raw, n_states),
                                 action_labels=action_labels(raw, n_actions),
                                 metadata={"name": name, "environment": name}, where=where)
