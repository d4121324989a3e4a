"""A Gymnasium environment for any :class:`~survival_em.core.model.SurvivalModel`.

Every random draw reads the model's own arrays: s₀ comes from
:func:`~survival_em.rl.simulate.sample_initial` (``initial``), and a step draws
A_{t+1}, s' and o' exactly as :func:`~survival_em.rl.simulate.sample_survives`,
:func:`~survival_em.rl.simulate.sample_next` and
:func:`~survival_em.rl.simulate.sample_observations` do: a uniform u < p(s[, a]) for
survival, and the inverse CDF of the row (the first k with ``row_cum[k] > u·row_cum[-1]``,
``row_cum`` the model's own per-row running sums ``transition_cdf`` /
``observation_cdf``, no renormalised copy). For speed (a step is a few
microseconds) the step does this in plain Python on ``memoryview`` s of the model's own
flat arrays (CSR ``indptr`` / ``indices``, the running sums, ``reward`` and ``survival``:
indexing one yields the same float64 or integer as a Python number, no copy and no
per-row cache), uniforms come from ``np_random`` in blocks of 1024, and
:func:`~survival_em.rl.draws.draw_row` finds k. So an
episode follows exactly the process whose exact values :func:`survival_em.evaluate`
computes (the tests compare frequencies and survival curves with them).

One step from (sₜ, oₜ) under aₜ::

    rₜ      = log P(A_{t+1} = 1 | sₜ[, aₜ])       (model.reward[sₜ, aₜ], the paper's reward)
    A_{t+1} ~ Bernoulli(p(sₜ[, aₜ]))               (sample_survives)
    dead  → terminated, the observation stays oₜ, info["state"] stays sₜ
    alive → sₜ₊₁ ~ P(· | sₜ, aₜ), oₜ₊₁ ~ P(· | sₜ₊₁) (sample_next, sample_observations)

The reward is returned on every step, the fatal one included, so the return of
an episode of lifetime L (L successful survival draws) is Σ_{t ≤ L} log p(sₜ, aₜ)
and E[Σ_{t<T} rₜ] over the process without death is ``T·J_T``.

Registered ids (on ``import survival_em.rl.env``; idempotent)
-----------------------------------------------------------
==============================  ==============================================================
``survival_em/PaperGrid-v0``    ``paper_grid(**kwargs)`` (built once per distinct kwargs and
                                cached), ``observation="index" | "tuple"``;
                                ``max_episode_steps = 10_000``
``survival_em/Survival-v0``     any model: ``gymnasium.make("survival_em/Survival-v0",
                                model=m)``; ``max_episode_steps = 10_000``
==============================  ==============================================================

Truncation comes only from Gymnasium's ``TimeLimit`` that ``gymnasium.make``
adds (override with ``max_episode_steps=N``, disable with ``max_episode_steps=-1``);
the bare :class:`SurvivalEnv` never truncates. Gymnasium 1.x has no plugin
entry points, so ``gymnasium.make("survival_em/PaperGrid-v0")`` needs
``import survival_em.rl.env`` first, or the module-qualified id
``gymnasium.make("survival_em.rl.env:survival_em/PaperGrid-v0")``.
"""

from __future__ import annotations

import functools
import operator
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from survival_em.core.model import SurvivalModel
from survival_em.rl.draws import draw_row
from survival_em.rl.simulate import sample_initial

__all__ = [
    "SurvivalEnv",
    "InvalidActionError",
    "PAPER_GRID_ID",
    "SURVIVAL_ID",
    "MAX_EPISODE_STEPS",
    "make_paper_grid_env",
    "make_survival_env",
    "register_envs",
]

PAPER_GRID_ID = "survival_em/PaperGrid-v0"
SURVIVAL_ID = "survival_em/Survival-v0"
#: The ``TimeLimit`` of both registered ids (the paper grid's optimal agents live
#: for hundreds of steps; 10,000 only stops a pathological immortal agent).
MAX_EPISODE_STEPS = 10_000
#: Number of s₀ drawn per call of ``sample_initial`` (one call costs O(S): for the
#: 196,344-state grid about 1 ms, so a draw per reset would dominate short episodes).
_INITIAL_BATCH = 256
#: Uniforms drawn per call of ``np_random.random`` by the step (one call costs ~1 µs).
_UNIFORM_BATCH = 1024
_OBSERVATION_MODES = ("index", "tuple")


class InvalidActionError(gymnasium.error.InvalidAction, ValueError):
    """An action that is not an integer in ``0 .. A − 1`` (a ``ValueError`` too)."""


def _tuple_space(labels) -> tuple[spaces.Tuple, tuple[str, ...]]:
    """``Tuple(Discrete(max − min + 1, start=min), ...)`` over the integer fields of ``labels``."""
    fields = labels.dtype.names
    parts = []
    for name in fields:
        column = labels[name]
        if not np.issubdtype(column.dtype, np.integer):
            raise ValueError(
                f"`observation` is 'tuple' but the field {name!r} of the model's "
                f"`observation_labels` has dtype {column.dtype}: expected integers"
            )
        low, high = int(column.min()), int(column.max())
        parts.append(spaces.Discrete(high - low + 1, start=low))
    return spaces.Tuple(parts), fields


class SurvivalEnv(gymnasium.Env):
    """A survival (PO)MDP as a Gymnasium environment, sampling only from the model's arrays.

    Parameters
    ----------
    model : SurvivalModel
        Any model; a fully observed one emits its state index as the observation.
    observation : {"index", "tuple"}
        ``"index"``: the observation index ``o ∈ Discrete(O)`` (``O = S`` when
        fully observed). ``"tuple"``: the decoded record ``observation_labels[o]``
        as a tuple of ints, for a model whose ``observation_labels`` is a
        structured array with integer fields; for :func:`~survival_em.worlds.grid.paper_grid`
        that is ``(x, a, b, c, Ê)``, with space ``Tuple(Discrete(n), Discrete(n),
        Discrete(n), Discrete(3, start=1), Discrete(bins))`` (``c ∈ {1, 2, 3}`` as
        in the spec, no offset). In general each field gets
        ``Discrete(max − min + 1, start=min)`` over the labels.
    render_mode : {None, "ansi"}
        ``"ansi"``: :meth:`render` returns a text picture (the grid for the
        paper grid, the state and observation labels otherwise).

    Attributes
    ----------
    model : SurvivalModel
    observation_mode : str
    observation_fields : tuple of str or None
        The field names of a tuple observation, in order.

    Raises
    ------
    ValueError
        When ``observation`` is neither mode, or is ``"tuple"`` and the model has
        no structured integer ``observation_labels``.

    Notes
    -----
    ``reset(seed, options)`` draws s₀ ~ ``initial`` and o₀ ~ P(·|s₀);
    ``options={"state": s}`` starts in ``s`` instead (o₀ is still drawn). ``info``
    is ``{"state": s₀, "alive": True}``.

    ``step(a)`` returns ``(o, r, terminated, False, info)`` with
    ``r = model.reward[s, a] = log P(A_{t+1}=1 | sₜ[, aₜ])`` on every step, and
    ``info = {"state": s, "log_survival_probability": r, "alive": bool}``. On
    death (``A_{t+1} = 0``) ``terminated`` is True and ``o`` and ``info["state"]``
    are those of the step's own sₜ (nothing is drawn after death); stepping
    again before :meth:`reset` raises ``gymnasium.error.ResetNeeded``.

    The s₀ draws come from :func:`~survival_em.rl.simulate.sample_initial` in
    batches of 256 (one call costs O(S)) and the step's uniforms in blocks of 1024; a
    seeded reset, or a new ``np_random``, discards both, so everything after
    ``reset(seed=k)`` is a function of ``k`` and the actions alone.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, model: SurvivalModel, *, observation: str = "index",
                 render_mode: str | None = None):
        if not isinstance(model, SurvivalModel):
            raise TypeError(f"`model` is a {type(model).__name__}: expected a SurvivalModel")
        if observation not in _OBSERVATION_MODES:
            raise ValueError(f"`observation` is {observation!r}: expected 'index' or 'tuple'")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"`render_mode` is {render_mode!r}: expected None or 'ansi'")
        self.model = model
        self.observation_mode = observation
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(model.n_actions)
        self.observation_fields = None
        self._obs_tuples = None
        if observation == "tuple":
            labels = model.observation_labels
            if labels is None or labels.dtype.names is None:
                raise ValueError(
                    "`observation` is 'tuple' but the model's `observation_labels` is "
                    f"{'None' if labels is None else f'of dtype {labels.dtype}'}: a tuple "
                    "observation needs a structured array (as paper_grid builds); use 'index'"
                )
            self.observation_space, self.observation_fields = _tuple_space(labels)
            self._obs_tuples = labels.tolist()  # o -> tuple of Python ints
        else:
            self.observation_space = spaces.Discrete(model.n_observations)
        self._n_actions = model.n_actions
        self._tables = None  # memoryviews of the model's flat arrays (_build_tables)
        self._uniforms: list[float] = []
        self._uniform_pos = 0
        self._uniform_rng = None
        self._initial_batch = np.empty(0, dtype=np.int64)
        self._initial_pos = 0
        self._initial_rng = None
        self._state = -1  # sₜ (the state of death after a termination)
        self._obs = -1  # oₜ
        self._running = False  # False before reset() and after a termination
        self._last_action = None

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: s₀ ~ P(s₀) (or ``options["state"]``), o₀ ~ P(·|s₀).

        Parameters
        ----------
        seed : int, optional
            Reseeds ``np_random`` (``gymnasium.Env.reset``).
        options : dict, optional
            ``{"state": s}`` starts in state ``s`` (for ground-truth checks).

        Returns
        -------
        observation, info
            ``info = {"state": s₀, "alive": True}``.
        """
        super().reset(seed=seed)
        if self._tables is None:
            self._tables = self._build_tables()
        rng = self.np_random
        if options and "state" in options:
            s = self._checked_state(options["state"])
        else:
            s = self._draw_initial(rng, reseeded=seed is not None)
        if seed is not None:
            self._uniform_rng = None  # everything after reset(seed=k) is a function of k
        self._state = s
        self._obs = self._draw_observation(s)
        self._running, self._last_action = True, None
        return self._observation(), {"state": s, "alive": True}

    def step(self, action):
        """One step: the reward, the survival draw, and (if alive) s' and o'.

        Parameters
        ----------
        action : int
            An integer in ``0 .. A − 1`` (Python or numpy integer).

        Returns
        -------
        observation, reward, terminated, truncated, info
            ``reward = log P(A_{t+1}=1 | sₜ[, aₜ])``; ``terminated`` iff the
            survival draw failed; ``truncated`` is always False (``TimeLimit``
            truncates); ``info`` as in the class Notes.

        Raises
        ------
        InvalidActionError
            When ``action`` is not an integer in ``0 .. A − 1``.
        gymnasium.error.ResetNeeded
            Before the first :meth:`reset` or after a termination.
        """
        if type(action) is int or isinstance(action, np.integer):
            a = int(action)
            if not 0 <= a < self._n_actions:
                raise InvalidActionError(
                    f"`action` is {a}: expected an integer in 0 .. {self._n_actions - 1}")
        else:
            a = self._checked_action(action)
        if not self._running:
            raise gymnasium.error.ResetNeeded(
                "step() called with no episode running: call reset() first (after a termination too)")
        s = self._state
        self._last_action = a
        row = s * self._n_actions + a
        indptr, indices, cum, reward_of, survival_of, p_by_row, obs_tables = self._tables
        reward = reward_of[row]
        pos = self._uniform_pos
        uniforms = self._uniforms
        if pos + 3 <= len(uniforms) and self._np_random is self._uniform_rng:
            # the common case, inlined: the next three uniforms of the block (the third is
            # used only for a partially observed model; unused ones stay for the next step)
            alive = uniforms[pos] < survival_of[row if p_by_row else s]  # sample_survives
            pos += 1
            if alive:  # sample_next, then sample_observations
                s = draw_row(indptr, indices, cum, row, uniforms[pos])
                pos += 1
                if obs_tables is None:
                    self._obs = s
                else:
                    self._obs = draw_row(*obs_tables, s, uniforms[pos])
                    pos += 1
                self._state = s
            else:
                self._running = False
            self._uniform_pos = pos
        else:  # a block boundary or a new generator: the same draws, one at a time
            alive = self._uniform() < survival_of[row if p_by_row else s]
            if alive:
                s = self._draw_row(indptr, indices, cum, row)
                self._obs = s if obs_tables is None else self._draw_row(*obs_tables, s)
                self._state = s
            else:
                self._running = False
        obs = self._obs if self._obs_tuples is None else self._obs_tuples[self._obs]
        return obs, reward, not alive, False, {
            "state": s, "log_survival_probability": reward, "alive": alive}

    def render(self) -> str | None:
        """The ``"ansi"`` picture of the current state (None, with a warning, without a mode)."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode: pass render_mode='ansi' at construction")
            return None
        if self._obs < 0:
            return "(no episode: call reset())\n"
        s, alive = self._state, self._running
        labels = self.model.state_labels
        if self.model.metadata.get("builder") == "paper_grid" and labels is not None:
            text = self._render_grid(labels[s])
        else:
            label = "" if labels is None else f" {labels[s]}"
            text = f"state {s}{label}\n"
        obs_label = self.model.observation_labels
        obs = f" {obs_label[self._obs]}" if obs_label is not None else ""
        act = self._last_action
        names = self.model.action_labels
        act_text = "-" if act is None else (str(names[act]) if names is not None else str(act))
        return text + f"observation {self._obs}{obs}; last action {act_text}; " \
                      f"{'alive' if alive else 'dead'}\n"

    # -- helpers ----------------------------------------------------------------------------
    def _uniform(self) -> float:
        """The next U(0, 1) of ``np_random`` (drawn in blocks; a new generator starts a block)."""
        pos = self._uniform_pos
        if pos >= len(self._uniforms) or self._np_random is not self._uniform_rng:
            self._uniform_rng = self.np_random
            self._uniforms = self._uniform_rng.random(_UNIFORM_BATCH).tolist()
            pos = 0
        self._uniform_pos = pos + 1
        return self._uniforms[pos]

    def _build_tables(self) -> tuple:
        """Memoryviews of the model's own flat arrays, indexed by Python ints in :meth:`step`."""
        model = self.model
        tm = model.transition_matrix
        surv = model.survival
        obs = model.observations

        def view(array):
            return memoryview(np.ascontiguousarray(array).reshape(-1))

        obs_tables = None if obs is None else (
            view(obs.indptr), view(obs.indices), view(model.observation_cdf))
        return (view(tm.indptr), view(tm.indices), view(model.transition_cdf),
                view(model.reward), view(surv), surv.ndim == 2, obs_tables)

    def _draw_row(self, indptr, indices, cum, row: int) -> int:
        """The inverse-CDF draw from CSR row ``row`` with the next uniform."""
        return draw_row(indptr, indices, cum, row, self._uniform())

    def _draw_observation(self, s: int) -> int:
        """o ~ P(· | s) by the inverse CDF of the model's row (o = s when fully observed)."""
        obs_tables = self._tables[-1]
        return s if obs_tables is None else self._draw_row(*obs_tables, s)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_tables"] = None  # memoryviews do not pickle: rebuilt on unpickling
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._tables = self._build_tables()

    def _observation(self):
        return self._obs if self._obs_tuples is None else self._obs_tuples[self._obs]

    def _draw_initial(self, rng: np.random.Generator, reseeded: bool) -> int:
        if reseeded or rng is not self._initial_rng or self._initial_pos >= self._initial_batch.size:
            self._initial_batch = sample_initial(self.model, _INITIAL_BATCH, rng)
            self._initial_pos = 0
            self._initial_rng = rng
        s = int(self._initial_batch[self._initial_pos])
        self._initial_pos += 1
        return s

    def _checked_state(self, state) -> int:
        try:
            s = operator.index(state)
        except TypeError:
            s = None
        if s is None or isinstance(state, (bool, np.bool_)) or not 0 <= s < self.model.n_states:
            raise ValueError(
                f"`options['state']` is {state!r}: expected an integer in 0 .. {self.model.n_states - 1}")
        return int(s)

    def _checked_action(self, action) -> int:
        try:
            a = None if isinstance(action, (bool, np.bool_)) else operator.index(action)
        except TypeError:
            a = None
        if a is None or not 0 <= a < self._n_actions:
            raise InvalidActionError(
                f"`action` is {action!r}: expected an integer in 0 .. {self._n_actions - 1}")
        return int(a)

    def _render_grid(self, label) -> str:
        from survival_em.worlds.grid import GridLayout

        layout = GridLayout.of(self.model)
        x, a, b, energy, c = (int(label[k]) for k in ("x", "a", "b", "E", "c"))
        rows = []
        for row in range(layout.height):
            cells = []
            for col in range(layout.width):
                i = row * layout.width + col
                mark = ("@" if i == x else "") + ("A" if i == a else "") + ("B" if i == b else "")
                cells.append(f"{mark or '.':<3}")
            rows.append("|" + "".join(cells) + "|")
        border = "+" + "-" * (3 * layout.width) + "+"
        eaten = {1: "nothing", 2: "A", 3: "B"}[c]
        return "\n".join([border, *rows, border]) + f"\nE = {energy}, ate {eaten}\n"


# -- registration ---------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _paper_grid_model(params: tuple) -> SurvivalModel:
    from survival_em.worlds.grid import paper_grid

    return paper_grid(**dict(params))


def make_paper_grid_env(*, observation: str = "index", render_mode: str | None = None,
                        **grid_params) -> SurvivalEnv:
    """The entry point of ``survival_em/PaperGrid-v0``.

    Parameters
    ----------
    observation, render_mode
        As for :class:`SurvivalEnv`.
    **grid_params
        Keywords of :func:`~survival_em.worlds.grid.paper_grid`; the model is built once
        per distinct set of keywords and cached (up to 4 models).

    Returns
    -------
    SurvivalEnv
    """
    model = _paper_grid_model(tuple(sorted(grid_params.items())))
    return SurvivalEnv(model, observation=observation, render_mode=render_mode)


def make_survival_env(*, model: SurvivalModel | None = None, observation: str = "index",
                      render_mode: str | None = None) -> SurvivalEnv:
    """The entry point of ``survival_em/Survival-v0``: ``model=`` is required.

    Raises
    ------
    TypeError
        When ``model`` is not given.
    """
    if model is None:
        raise TypeError(
            f"`model` is required: gymnasium.make({SURVIVAL_ID!r}, model=SurvivalModel(...))")
    return SurvivalEnv(model, observation=observation, render_mode=render_mode)


# ``gymnasium.make`` reads an entry point's ``metadata`` to validate ``render_mode``.
make_paper_grid_env.metadata = SurvivalEnv.metadata
make_survival_env.metadata = SurvivalEnv.metadata


def register_envs() -> None:
    """Register both ids with Gymnasium (done on import; calling it again is a no-op)."""
    for env_id, entry in ((PAPER_GRID_ID, "make_paper_grid_env"), (SURVIVAL_ID, "make_survival_env")):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:{entry}",
                               max_episode_steps=MAX_EPISODE_STEPS)


register_envs()
