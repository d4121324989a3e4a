"""Random tiny survival models and policies, and hypothesis strategies that draw them.

Needs ``hypothesis``, the ``test`` extra (``pip install survival-em[test]``).
:func:`random_model` and :func:`random_policy` are plain functions of a seed;
:func:`models`, :func:`policies`, :func:`horizons` and :func:`model_and_policy`
are hypothesis strategies built on them.

Every random array comes from ``numpy.random.default_rng(seed)`` with an
explicit seed (the strategies draw that integer seed, so hypothesis replays and
shrinks a failure exactly).  The models are chosen to reach the edges the exact
code must handle:

* rows that are Dirichlet draws normalised so that |Σ row − 1| <= 1e-15;
* sparse rows with exact zeros (down to one-hot rows: deterministic moves);
* near-deterministic rows, like (1 − 1e-9, 1e-9);
* survival in (0, 1], sometimes exactly 1 and sometimes tiny (1e-300, 1e-150)
  or near 1 (1 − 1e-9), per state or per (state, action);
* an initial distribution that is sometimes a point mass;
* with ``zeros=True`` (never by default): survival exactly 0 (sure death) at some
  states or (state, action) pairs, down to every action of a state.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from hypothesis import strategies as st

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Over, Policy
from survival_em.verify.oracle import MAX_TRAJECTORIES, n_trajectories
from survival_em.worlds.random_models import ROW_SUM_TOLERANCE, random_model, random_policy

__all__ = [
    "random_model",
    "random_policy",
    "models",
    "policies",
    "horizons",
    "model_and_policy",
    "ModelPolicy",
    "ROW_SUM_TOLERANCE",
    "with_sure_death",
]

class ModelPolicy(NamedTuple):
    """What :func:`model_and_policy` draws."""

    model: SurvivalModel
    policy: Policy
    horizon: int


def _flag(draw, value: bool | None) -> bool:
    return draw(st.booleans()) if value is None else bool(value)


def _seeds():
    return st.integers(min_value=0, max_value=2**32 - 1)


def horizons(max_horizon: int = 4, min_horizon: int = 1):
    """Horizons T in ``min_horizon .. max_horizon`` (shrinking towards the smallest)."""
    return st.integers(min_value=min_horizon, max_value=max_horizon)


@st.composite
def models(
    draw,
    *,
    min_states: int = 1,
    max_states: int = 4,
    max_actions: int = 3,
    max_observations: int = 3,
    observed: bool | None = None,
    survival_per_action: bool | None = None,
    near_deterministic: bool | None = None,
    extreme_survival: bool | None = None,
    zeros: bool | None = False,
) -> SurvivalModel:
    """Random tiny :class:`SurvivalModel` s via :func:`random_model`.

    Parameters
    ----------
    min_states, max_states : int
        Bounds on S.
    max_actions, max_observations : int
        Upper bounds on A and O (each >= 1).
    observed : bool, optional
        True: fully observed (an MDP, no ``observations``); False: a POMDP
        with 1 .. ``max_observations`` observations; None: either.
    survival_per_action, near_deterministic, extreme_survival : bool, optional
        Passed to :func:`random_model`; None lets hypothesis choose.
    zeros : bool, optional
        True: set some survival entries to exactly 0 (sure death; at least one); None:
        hypothesis chooses; False (the default): none.

    Sparse rows and a point-mass initial distribution are drawn too; the
    integer seed is drawn last but one, so a failure shrinks to small sizes.
    """
    n_states = draw(st.integers(min_value=min_states, max_value=max_states))
    n_actions = draw(st.integers(min_value=1, max_value=max_actions))
    fully = _flag(draw, observed)
    n_obs = None if fully else draw(st.integers(min_value=1, max_value=max_observations))
    model = random_model(
        draw(_seeds()),
        n_states,
        n_actions,
        n_obs,
        survival_per_action=_flag(draw, survival_per_action),
        sparse=draw(st.booleans()),
        near_deterministic=_flag(draw, near_deterministic),
        extreme_survival=_flag(draw, extreme_survival),
        point_initial=draw(st.booleans()),
    )
    if not _flag(draw, zeros):
        return model
    return with_sure_death(model, draw(st.lists(st.booleans(), min_size=model.survival.size,
                                                max_size=model.survival.size)))


def with_sure_death(model: SurvivalModel, mask) -> SurvivalModel:
    """``model`` with survival 0 where ``mask`` (flat over ``model.survival``) is True; at
    least the first entry is zeroed when none is."""
    mask = np.asarray(mask, dtype=bool).reshape(model.survival.shape)
    if not mask.any():
        mask.flat[0] = True
    survival = np.where(mask, 0.0, model.survival)
    return SurvivalModel(model.transition_matrix, survival, model.initial, model.observations)


@st.composite
def policies(
    draw,
    model: SurvivalModel,
    horizon: int | None = None,
    time_varying: bool | None = None,
    deterministic: bool | None = None,
    over: Over | None = None,
) -> Policy:
    """Random :class:`~survival_em.core.policy.Policy` for ``model`` via :func:`random_policy`.

    Parameters
    ----------
    model : SurvivalModel
    horizon : int, optional
        T for time-varying policies.  When None, ``time_varying=None`` means
        stationary, and ``time_varying=True`` draws T from :func:`horizons`
        (read it back as ``policy.horizon``).
    time_varying, deterministic : bool, optional
        None lets hypothesis choose.
    over : {"state", "observation"}, optional
        None lets hypothesis choose (an observation policy of a fully observed
        model reads oₜ = sₜ).

    Probability tables are strictly positive or have exact zeros, both drawn.
    """
    tv = time_varying
    if tv is None:
        tv = False if horizon is None else draw(st.booleans())
    t = (horizon if horizon is not None else draw(horizons())) if tv else None
    x = over if over is not None else draw(st.sampled_from(["state", "observation"]))
    return random_policy(
        draw(_seeds()),
        model,
        t,
        over=x,
        deterministic=_flag(draw, deterministic),
        zeros=draw(st.booleans()),
    )


@st.composite
def model_and_policy(
    draw,
    *,
    min_states: int = 1,
    max_states: int = 4,
    max_actions: int = 3,
    max_observations: int = 3,
    observed: bool | None = None,
    survival_per_action: bool | None = None,
    near_deterministic: bool | None = None,
    extreme_survival: bool | None = None,
    zeros: bool | None = False,
    max_horizon: int = 4,
    time_varying: bool | None = None,
    deterministic: bool | None = None,
    over: Over | None = None,
    max_trajectories: int | None = MAX_TRAJECTORIES,
) -> ModelPolicy:
    """A :class:`ModelPolicy` ``(model, policy, horizon)`` for comparisons with the oracle.

    :func:`models`, :func:`horizons` and :func:`policies` drawn together (the
    policy fits the horizon; keyword arguments as there).  The horizon is drawn
    from 1 .. ``max_horizon``, capped so that the model has at most
    ``max_trajectories`` trajectories (default the oracle's limit, so that
    :func:`~survival_em.verify.oracle.brute_force` accepts every draw; T = 1 is kept
    even if it exceeds the limit).  ``max_trajectories=None``: no cap.
    """
    model = draw(
        models(
            min_states=min_states,
            max_states=max_states,
            max_actions=max_actions,
            max_observations=max_observations,
            observed=observed,
            survival_per_action=survival_per_action,
            near_deterministic=near_deterministic,
            extreme_survival=extreme_survival,
            zeros=zeros,
        )
    )
    top = max_horizon
    if max_trajectories is not None:
        while top > 1 and n_trajectories(model, top) > max_trajectories:
            top -= 1
    horizon = draw(horizons(top))
    tv = draw(st.booleans()) if time_varying is None else time_varying
    policy = draw(policies(model, horizon, time_varying=tv, deterministic=deterministic, over=over))
    return ModelPolicy(model, policy, horizon)
