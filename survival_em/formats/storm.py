"""PRISM, JANI and DRN models through Storm (stormpy), as survival MDPs.

Storm builds the explicit MDP (or DTMC: one choice per state); the user names the death:

* ``death_label="L"``: reaching a state labelled L is death. A state in L has survival 0
  (it is dead already); from s ∉ L,

      p(s, a)      = Σ_{s' ∉ L} P(s'|s,a),
      P(s' | s, a) = P(s'|s,a) / p(s, a)   for s' ∉ L   (the next state given survival),

  so log W₀(s) of :func:`~survival_em.mdp.planning.survival_dp` over T steps is
  log(1 − Pmin_s[F≤T "L"]) on every state. A row with p(s, a) = 0 keeps Storm's own P.
* ``survival_reward="name"``: the reward structure ``name`` holds p(s, a) ∈ [0, 1] (its
  state-action rewards, else its state rewards), multiplied into the above when both are given.

Choices: Storm's states have different numbers of choices; the model has A = the largest.
**Padding**: at a state with k < A choices, action j ≥ k is a copy of its choice 0 (same
successors and survival), which changes no optimum (a maximum over repeated choices is the
same) and adds no behaviour; ``metadata["choices"]`` lists each state's k when any was padded.
States and their order are Storm's; the initial distribution is uniform over Storm's initial
states unless ``initial`` is given. stormpy is optional (``pip install survival-em[storm]``).

:func:`read_drn` reads back :func:`survival_em.formats.drn.to_drn` with ``death_label="dead",
drop_death=True``: the same model, to the rounding of p·P/p (about 1e-16).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.formats._errors import FormatError

__all__ = ["read_prism", "read_jani", "read_drn", "from_storm_model"]


def _stormpy():
    try:
        import stormpy
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("reading PRISM/JANI/DRN needs stormpy: `pip install survival-em[storm]` "
                          "(or `pip install stormpy`)") from err
    return stormpy


def _entry_value(entry) -> float:
    value = entry.value  # a property in stormpy 2, a method in older releases
    return float(value() if callable(value) else value)


def _rows(storm_model):
    """Per state: a list of choices, each a dict {s': P(s'|s, choice)}."""
    matrix = storm_model.transition_matrix
    out = []
    for s in range(storm_model.nr_states):
        lo, hi = matrix.get_row_group_start(s), matrix.get_row_group_end(s)
        out.append([{e.column: _entry_value(e) for e in matrix.get_row(r)} for r in range(lo, hi)])
    return out


def _reward_survival(storm_model, name: str, choices_of) -> list:
    if name not in storm_model.reward_models:
        raise FormatError(f"`survival_reward` {name!r}: the model's reward structures are "
                          f"{sorted(storm_model.reward_models)}")
    rm = storm_model.reward_models[name]
    if rm.has_state_action_rewards:
        flat = np.asarray(rm.state_action_rewards, dtype=np.float64)
    elif rm.has_state_rewards:
        flat = np.repeat(np.asarray(rm.state_rewards, dtype=np.float64), choices_of)
    else:
        raise FormatError(f"`survival_reward` {name!r} has neither state nor state-action rewards")
    bad = ~((flat >= 0) & (flat <= 1))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FormatError(f"`survival_reward` {name!r}: choice {k} holds {flat[k]!r}, not a "
                          "survival probability in [0, 1]")
    return np.split(flat, np.cumsum(choices_of)[:-1])


def from_storm_model(storm_model, *, death_label: str | None = None,
                     survival_reward: str | None = None, initial=None, drop_death: bool = False,
                     source: str = "<storm>", atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """The survival MDP of a stormpy sparse MDP or DTMC (see the module docstring).

    ``drop_death=True`` leaves the states of ``death_label`` out (none may be initial): the
    model then has Storm's other states, in order (``metadata["storm_states"]``).
    """
    if death_label is None and survival_reward is None:
        raise FormatError(f"`{source}`: name the death: `death_label` (reaching a labelled state "
                          "is death) or `survival_reward` (a reward structure holding p(s, a))")
    n_storm = storm_model.nr_states
    rows = _rows(storm_model)
    choices_of = np.array([len(r) for r in rows])
    dead = np.zeros(n_storm, bool)
    if death_label is not None:
        labels = storm_model.labeling.get_labels()
        if death_label not in labels:
            raise FormatError(f"`death_label` {death_label!r}: `{source}` has the labels "
                              f"{sorted(labels)}")
        dead[list(storm_model.labeling.get_states(death_label))] = True
    q = (_reward_survival(storm_model, survival_reward, choices_of) if survival_reward
         else [np.ones(k) for k in choices_of])
    if initial is None:
        initial = np.zeros(n_storm)
        initial[list(storm_model.initial_states)] = 1.0 / len(storm_model.initial_states)
    initial = np.asarray(initial, dtype=np.float64)
    keep = np.flatnonzero(~dead) if drop_death else np.arange(n_storm)
    if drop_death and (initial[dead] > 0).any():
        raise FormatError(f"`drop_death`: the initial state {int(np.flatnonzero(dead & (initial > 0))[0])}"
                          f" carries the death label {death_label!r}")
    new_index = -np.ones(n_storm, dtype=np.int64)
    new_index[keep] = np.arange(keep.size)
    n_s, n_a = keep.size, int(choices_of.max())
    trans = np.zeros((n_a, n_s, n_s))
    surv = np.zeros((n_s, n_a))
    for i, s in enumerate(keep.tolist()):
        for a in range(n_a):
            c = a if a < choices_of[s] else 0                     # the documented padding
            succ = rows[s][c]
            if dead[s]:
                p, dist = 0.0, succ
            else:
                dist = {t: v for t, v in succ.items() if not dead[t]}
                p = float(sum(dist.values()))
                dist = {t: v / p for t, v in dist.items()} if p > 0 else succ
            surv[i, a] = p * q[s][c]
            for t, v in dist.items():
                if new_index[t] >= 0:
                    trans[a, i, new_index[t]] += v
                elif surv[i, a] > 0:   # pragma: no cover - only dead states are dropped
                    raise FormatError(f"`{source}`: state {s} moves to a dropped state {t}")
    meta = {"name": Path(source).name, "format": "storm", "source": str(source),
            "death_label": death_label, "survival_reward": survival_reward,
            "model_type": str(storm_model.model_type), "storm_states": keep.tolist()}
    if (choices_of < n_a).any():
        meta["choices"] = choices_of.tolist()
        meta["padding"] = "action j >= k at a state with k choices is a copy of its choice 0"
    # Rows of the dropped-to states whose survival is 0 may keep mass on dropped states: they
    # are never used, so they become self-loops (documented: p = 0 rows carry no information).
    sums = trans.sum(axis=2)
    for a, i in zip(*np.nonzero(np.abs(sums - 1) > atol), strict=True):
        if surv[i, a] > 0:
            raise FormatError(f"`{source}`: the row of state {keep[i]}, choice {a} sums to "
                              f"{sums[a, i]!r}, not 1")
        trans[a, i] = 0.0
        trans[a, i, i] = 1.0
    return SurvivalModel(trans, surv, initial[keep], action_labels=None, metadata=meta, atol=atol)


def _constants(stormpy, program, constants: str | None):
    if constants:
        program = program.define_constants(
            stormpy.parse_constants_string(program.expression_manager, constants))
    return program


def _build(stormpy, what, source: str, properties=None):
    try:
        return stormpy.build_model(what) if properties is None else stormpy.build_model(what, properties)
    except Exception as err:  # stormpy raises its own StormError / RuntimeError types
        raise FormatError(f"`{source}`: Storm cannot build the model: {err}") from None


def read_prism(path: str | os.PathLike, *, death_label: str | None = None,
               survival_reward: str | None = None, constants: str | None = None,
               initial=None, atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """A PRISM MDP/DTMC file (``.prism``, ``.nm``, ``.pm``); ``constants``: e.g. ``"N=3,K=2"``."""
    stormpy = _stormpy()
    try:
        program = _constants(stormpy, stormpy.parse_prism_program(str(path)), constants)
    except Exception as err:
        raise FormatError(f"`{path}`: not a PRISM program Storm can parse: {err}") from None
    model = _build(stormpy, program, str(path))
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, source=str(path), atol=atol)


def read_jani(path: str | os.PathLike, *, death_label: str | None = None,
              survival_reward: str | None = None, initial=None,
              atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """A JANI model file (``.jani``), built with the file's own properties, so that their
    atomic expressions are labels too (e.g. ``"((s = 7) & (d = 6))"`` in stormpy's die.jani)."""
    stormpy = _stormpy()
    try:
        jani, properties = stormpy.parse_jani_model(str(path))
    except Exception as err:
        raise FormatError(f"`{path}`: not a JANI model Storm can parse: {err}") from None
    model = _build(stormpy, jani, str(path), properties)
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, source=str(path), atol=atol)


def read_drn(path: str | os.PathLike, *, death_label: str | None = None,
             survival_reward: str | None = None, initial=None, drop_death: bool = False,
             atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """A Storm DRN file (``.drn``), e.g. one written by :func:`~survival_em.formats.drn.to_drn`."""
    stormpy = _stormpy()
    if not Path(path).is_file():
        raise FormatError(f"`path` {str(path)!r}: no such file")
    try:
        model = stormpy.build_model_from_drn(str(path))
    except Exception as err:
        raise FormatError(f"`{path}`: not a DRN file Storm can read: {err}") from None
    return from_storm_model(model, death_label=death_label, survival_reward=survival_reward,
                            initial=initial, drop_death=drop_death, source=str(path), atol=atol)
