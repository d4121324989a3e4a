"""Policies: validated action tables, kept apart from models and solvers.

A :class:`Policy` is ``π(a | x)`` with ``x`` a state (a Markov policy) or an
observation (a memoryless policy acting through ``P(o | s)``), either
stationary or time-varying over a fixed horizon, and stored either as
probabilities or as deterministic action indices:

==========================  =============================================
``table`` shape / dtype      meaning
==========================  =============================================
``(X, A)`` float             stationary π(a | x)
``(T, X, A)`` float          time-varying π_t(a | x), t = 0 .. T-1
``(X,)`` int                 stationary deterministic, action index per x
``(T, X)`` int               time-varying deterministic
==========================  =============================================

``X`` is ``S`` when ``over == "state"`` and ``O`` when ``over == "observation"``.
An observation policy acts on states as ``π_t(a | s) = Σ_o P(o | s) π_t(a | o)``;
that is exact for every quantity of a trajectory's states and actions.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

from survival_em.core.checks import check_real_dtype, check_tolerance
from survival_em.core.errors import PolicyError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel

__all__ = [
    "Policy",
    "as_policy",
    "markov_policy",
    "deterministic_policy",
    "observation_policy",
    "uniform_policy",
    "state_policy_at",
    "policy_table",
]

Over = Literal["state", "observation"]


class _PolicyFields(NamedTuple):
    table: np.ndarray
    over: Over
    n_actions: int


class Policy(_PolicyFields):
    """A validated policy (a named tuple: ``table``, ``over``, ``n_actions``).

    table: π as probabilities ``(T?, X, A)`` (float64) or actions ``(T?, X)`` (int).
    over: ``"state"`` (x = s) or ``"observation"`` (x = o).
    n_actions: A.

    ``Policy(table, over, n_actions)`` validates what it is given (``atol`` on the row sums,
    default :data:`~survival_em.core.model.ROW_SUM_ATOL`): a float table must hold finite
    probabilities ``>= 0`` whose rows sum to 1, an integer table actions in ``0 .. A-1``; bool,
    complex, string and object tables raise :class:`PolicyError`. So do ``_make`` and
    ``_replace``. The table is stored read-only (copied unless it already is). The fit to a
    model (X = S or O) is checked by :func:`as_policy` and every function taking a policy.
    """

    __slots__ = ()

    def __new__(cls, table, over: Over, n_actions: int, *, atol: float = ROW_SUM_ATOL):
        return _PolicyFields.__new__(cls, *_validate_fields(table, over, n_actions, atol))

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def __reduce__(self):  # pickle/copy rebuild the validated tuple without re-checking
        return (trusted_policy, tuple(self))

    @property
    def deterministic(self) -> bool:
        return np.issubdtype(self.table.dtype, np.integer)

    @property
    def time_varying(self) -> bool:
        return self.table.ndim == (2 if self.deterministic else 3)

    @property
    def horizon(self) -> int | None:
        """T for a time-varying policy, None for a stationary one."""
        return int(self.table.shape[0]) if self.time_varying else None


def trusted_policy(table: np.ndarray, over: Over, n_actions: int) -> Policy:
    """A Policy from fields already validated here (private)."""
    if table.flags.writeable:
        table = _readonly(table)
    return _PolicyFields.__new__(Policy, table, over, n_actions)


def action_table(model: SurvivalModel, horizon: int) -> np.ndarray:
    """An empty (T, S) table of action indices in the dtype :func:`deterministic_policy` keeps
    (int8 for up to 127 actions), for a planner to fill in place (private)."""
    return np.empty((horizon, model.n_states), dtype=_action_dtype(model.n_actions))


def trusted_actions(model: SurvivalModel, actions: np.ndarray) -> Policy:
    """The deterministic policy of a planner's own filled :func:`action_table` (its argmaxes:
    valid by construction), made read-only in place, without a copy (private)."""
    actions.flags.writeable = False  # so that trusted_policy keeps it as it is
    return trusted_policy(actions, "state", model.n_actions)


def _action_dtype(n_actions: int):
    return np.int8 if n_actions <= 127 else np.int32


def _validate_fields(table, over, n_actions, atol) -> tuple[np.ndarray, str, int]:
    if over not in ("state", "observation"):
        raise PolicyError(f"`over` is {over!r}: expected 'state' or 'observation'")
    if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or n_actions < 1:
        raise PolicyError(f"`n_actions` is {n_actions!r}: expected an integer >= 1")
    n_actions = int(n_actions)
    raw = _raw_array("table", table)
    if raw.dtype.kind in "iu":
        if raw.ndim not in (1, 2) or (raw.ndim == 2 and raw.shape[0] == 0):
            raise PolicyError(f"`table` has shape {raw.shape}: an action table is (X,) or (T, X)")
        _check_actions("table", raw, n_actions)
        dtype = np.int8 if n_actions <= 127 else np.int32
        table = raw if raw.dtype == dtype and not raw.flags.writeable else _readonly(raw.astype(dtype))
        return table, over, n_actions
    probs = _check_probs("table", raw, raw.shape[-2] if raw.ndim >= 2 else 0, n_actions, atol)
    return probs, over, n_actions


def _raw_array(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise PolicyError(f"`{name}` is not a rectangular array ({exc})") from None
    check_real_dtype(name, arr.dtype, PolicyError)
    return arr


def _check_actions(name: str, raw: np.ndarray, n_actions: int) -> None:
    flat = raw.ravel()
    bad = (flat < 0) | (flat >= n_actions)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        idx = ", ".join(map(str, np.unravel_index(k, raw.shape)))
        raise PolicyError(
            f"`{name}[{idx}]` is {int(flat[k])!r}: expected an action in 0 .. {n_actions - 1}"
        )


def _n_x(model: SurvivalModel, over: Over) -> int:
    if over == "state":
        return model.n_states
    if over == "observation":
        return model.n_observations
    raise PolicyError(f"`over` is {over!r}: expected 'state' or 'observation'")


def _readonly(x: np.ndarray) -> np.ndarray:
    x = np.array(x, copy=True)
    x.flags.writeable = False
    return x


def _validate_probs(probs, n_x: int, n_actions: int, atol: float) -> np.ndarray:
    return _check_probs("policy", _raw_array("policy", probs), n_x, n_actions, atol)


def _check_probs(name: str, raw: np.ndarray, n_x: int, n_actions: int, atol) -> np.ndarray:
    atol = check_tolerance("atol", atol, PolicyError)
    p = raw.astype(np.float64, copy=False)
    if p.ndim not in (2, 3) or p.shape[-2:] != (n_x, n_actions) or n_x == 0:
        raise PolicyError(
            f"`{name}` has shape {p.shape}: expected ({n_x}, {n_actions}) or "
            f"(T, {n_x}, {n_actions})"
        )
    if p.ndim == 3 and p.shape[0] == 0:
        raise PolicyError(f"`{name}` has horizon 0: a time-varying policy needs T >= 1")
    # Two passes over the table when it is valid (a min and the row sums, as one BLAS product,
    # far faster than a reduction over a short last axis; NaN fails `>= 0`, +inf makes its row
    # sum inf); the offending entry is searched for only on failure.
    sums = (p.reshape(-1, n_actions) @ np.ones(n_actions)).reshape(p.shape[:-1])
    err = np.abs(sums - 1.0)
    if not (p.min() >= 0 and err.max() <= atol):
        flat = p.ravel()
        bad = ~np.isfinite(flat) | (flat < 0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            idx = ", ".join(map(str, np.unravel_index(k, p.shape)))
            raise PolicyError(
                f"`{name}[{idx}]` is {float(flat[k])!r}: probabilities are finite and >= 0")
    worst = np.unravel_index(int(np.argmax(err)), err.shape)
    if err[worst] > atol:
        idx = ", ".join(map(str, worst))
        raise PolicyError(
            f"`{name}[{idx}]` sums to {float(sums[worst])!r}, not 1 "
            f"(|error| {err[worst]:.3g} > atol {atol:g}; nothing is renormalised)"
        )
    return p if p is raw and not p.flags.writeable else _readonly(p)


def markov_policy(model: SurvivalModel, probs, *, atol: float = ROW_SUM_ATOL) -> Policy:
    """A state-based policy from probabilities ``(S, A)`` or ``(T, S, A)``."""
    return trusted_policy(_validate_probs(probs, model.n_states, model.n_actions, atol), "state",
                    model.n_actions)


def observation_policy(model: SurvivalModel, probs, *, atol: float = ROW_SUM_ATOL) -> Policy:
    """A memoryless observation-based policy from ``(O, A)`` or ``(T, O, A)``."""
    return trusted_policy(_validate_probs(probs, model.n_observations, model.n_actions, atol),
                    "observation", model.n_actions)


def deterministic_policy(model: SurvivalModel, actions, *, over: Over = "state") -> Policy:
    """A deterministic policy from action indices ``(X,)`` or ``(T, X)``."""
    n_x = _n_x(model, over)
    try:
        raw = np.asarray(actions)
    except (ValueError, TypeError) as exc:
        raise PolicyError(f"`actions` is not a rectangular array ({exc})") from None
    if raw.ndim not in (1, 2) or raw.shape[-1] != n_x or (raw.ndim == 2 and raw.shape[0] == 0):
        raise PolicyError(f"`actions` has shape {raw.shape}: expected ({n_x},) or (T, {n_x})")
    if raw.dtype.kind not in "iu":
        raise PolicyError(f"`actions` has dtype {raw.dtype}: expected integer action indices")
    _check_actions("actions", raw, model.n_actions)
    return trusted_policy(_readonly(raw.astype(_action_dtype(model.n_actions))), over, model.n_actions)


def uniform_policy(model: SurvivalModel) -> Policy:
    """The stationary uniformly random policy π(a | s) = 1/A."""
    probs = np.full((model.n_states, model.n_actions), 1.0 / model.n_actions)
    probs.flags.writeable = False
    return trusted_policy(probs, "state", model.n_actions)


def as_policy(model: SurvivalModel, policy) -> Policy:
    """Validate ``policy`` against ``model``.

    A :class:`Policy` is checked for fit; a raw float array is read as a Markov
    (state-based) policy, a raw integer array as deterministic actions per
    state. Observation-based policies must be built with
    :func:`observation_policy` (an ``(S, A)`` and an ``(O, A)`` table cannot be
    told apart when ``S == O``).
    """
    if isinstance(policy, Policy):
        n_x = _n_x(model, policy.over)
        shape = policy.table.shape
        x_axis = -1 if policy.deterministic else -2
        if policy.n_actions != model.n_actions or shape[x_axis] != n_x:
            raise PolicyError(
                f"`policy` has table shape {shape} over {policy.over}s with "
                f"{policy.n_actions} actions; the model has {n_x} {policy.over}s and "
                f"{model.n_actions} actions"
            )
        return policy
    raw = _raw_array("policy", policy)
    if raw.dtype.kind in "iu":
        return deterministic_policy(model, raw)
    return markov_policy(model, raw)


def check_policy_horizon(policy: Policy, horizon: int) -> None:
    """Raise unless a time-varying ``policy`` covers exactly ``horizon`` steps."""
    if policy.time_varying and policy.horizon != horizon:
        raise PolicyError(
            f"`policy` is time-varying over T={policy.horizon} steps but `horizon` is "
            f"{horizon}: they must agree"
        )


def table_probs_at(policy: Policy, t: int) -> np.ndarray:
    table = policy.table[t] if policy.time_varying else policy.table
    if not policy.deterministic:
        return table
    probs = np.zeros((table.shape[0], policy.n_actions))
    probs[np.arange(table.shape[0]), table] = 1.0
    return probs


def state_policy_at(model: SurvivalModel, policy: Policy, t: int) -> np.ndarray:
    """π_t(a | s) as an ``(S, A)`` array (through P(o | s) for observation policies)."""
    probs = table_probs_at(policy, t)
    if policy.over == "state" or model.observations is None:
        return probs
    return np.asarray(model.observations @ probs)


def policy_table(model: SurvivalModel, policy, horizon: int) -> np.ndarray:
    """The dense ``(T, S, A)`` table π_t(a | s); for small models and tests."""
    pol = as_policy(model, policy)
    check_policy_horizon(pol, horizon)
    return np.stack([state_policy_at(model, pol, t) for t in range(horizon)])
