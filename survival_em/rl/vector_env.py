"""A native Gymnasium ``VectorEnv``: N copies of any model, stepped by batched numpy draws.

Each copy follows exactly the rules of :class:`~survival_em.rl.env.SurvivalEnv` (the same
reward, termination and observation), and every draw of a step is one batched call of
:mod:`survival_em.rl.simulate` over the copies that need it, reading the model's own arrays
(``initial``, ``observations``, ``survival``, the row CDFs of ``transition_matrix``), by
the rules of ``sample_initial``, ``sample_survives``, ``sample_next`` and
``sample_observations`` (the last two by a vectorised binary search for the same index)::

    rₜ       = model.reward[sₜ, aₜ] = log P(A_{t+1} = 1 | sₜ[, aₜ])       (every copy)
    A_{t+1} ~ Bernoulli(p(sₜ[, aₜ]))                                     (sample_survives)
    dead  → terminated; the observation stays oₜ and info["state"] stays sₜ
    alive → sₜ₊₁ ~ P(· | sₜ, aₜ), oₜ₊₁ ~ P(· | sₜ₊₁)                     (inverse CDF of the rows)

Autoreset follows Gymnasium 1.x's default, ``AutoresetMode.NEXT_STEP``
(``metadata["autoreset_mode"]``): the step after a copy terminated or was truncated resets
that copy (s₀ ~ P(s₀), o₀ ~ P(·|s₀)), ignores its action, and returns its new o₀ with reward
0, ``terminated = truncated = False``. ``max_episode_steps`` (None: never) truncates a copy
whose episode has lasted that many steps, as Gymnasium's ``TimeLimit`` does for the single
environment.

Spaces: ``single_observation_space = Discrete(O)`` (the observation index; O = S for a
fully observed model), ``single_action_space = Discrete(A)``, and their batches
``MultiDiscrete([O]*N)``, ``MultiDiscrete([A]*N)``; observations are int64 arrays (N,),
rewards float64, terminations and truncations bool. ``info`` holds ``"state"`` (int64 (N,)),
``"alive"`` (bool (N,): False for a copy whose survival draw failed this step) and their
``"_state"``, ``"_alive"`` masks (all True), Gymnasium's vector-info convention.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from survival_em.core.model import SurvivalModel
from survival_em.rl.draws import draw_rows
from survival_em.rl.env import InvalidActionError
from survival_em.rl.simulate import sample_initial, sample_survives

__all__ = ["SurvivalVectorEnv"]


class SurvivalVectorEnv(VectorEnv):
    """N independent copies of a survival (PO)MDP, stepped together by batched draws.

    Parameters
    ----------
    model : SurvivalModel
        Any model.
    num_envs : int
        N ≥ 1.
    max_episode_steps : int, optional
        Truncate a copy after this many steps of its episode (None: never).

    Raises
    ------
    ValueError
        When ``num_envs`` or ``max_episode_steps`` is not a positive integer.

    Notes
    -----
    ``reset(seed, options)`` resets every copy; ``options={"state": s}`` (an int or an
    int array (N,)) starts the copies in those states (o₀ is still drawn). ``step(actions)``
    takes an int array (N,) in ``0 .. A − 1``; bad actions raise
    :class:`~survival_em.rl.env.InvalidActionError` naming the copy and the value. The
    autoreset's s₀ come from blocks of max(4N, 256) ``sample_initial`` draws (one call
    costs O(S)); everything after ``reset(seed=k)`` is a function of k and the actions.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, model: SurvivalModel, num_envs: int, *, max_episode_steps: int | None = None):
        if not isinstance(model, SurvivalModel):
            raise TypeError(f"`model` is a {type(model).__name__}: expected a SurvivalModel")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"`num_envs` is {num_envs!r}: expected an integer >= 1")
        if max_episode_steps is not None and (
                isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer))
                or max_episode_steps < 1):
            raise ValueError(
                f"`max_episode_steps` is {max_episode_steps!r}: expected None or an integer >= 1")
        self.model = model
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = None
        self.single_observation_space = spaces.Discrete(model.n_observations)
        self.single_action_space = spaces.Discrete(model.n_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._states = np.zeros(n, dtype=np.int64)
        self._obs = np.zeros(n, dtype=np.int64)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False
        self._initial_block = np.empty(0, dtype=np.int64)
        self._initial_pos = 0

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every copy: s₀ ~ P(s₀) (or ``options["state"]``), o₀ ~ P(·|s₀).

        Returns
        -------
        observations, info
            int64 (N,) observations; ``info = {"state", "alive", "_state", "_alive"}``.
        """
        super().reset(seed=seed)
        rng = self.np_random
        n = self.num_envs
        if options and "state" in options:
            self._states[:] = self._checked_states(options["state"])
        else:
            self._states[:] = sample_initial(self.model, n, rng)
        self._obs[:] = self._draw_observations(self._states)
        self._elapsed[:] = 0
        self._autoreset[:] = False
        self._started = True
        self._initial_block, self._initial_pos = np.empty(0, dtype=np.int64), 0
        return self._obs.copy(), self._info(np.ones(n, dtype=bool))

    def step(self, actions):
        """One step of every copy (a copy that ended on the previous step is reset instead).

        Returns
        -------
        observations, rewards, terminations, truncations, info
            As in the module docstring.
        """
        if not self._started:
            raise gymnasium.error.ResetNeeded("step() called before reset()")
        acts = self._checked_actions(actions)
        model, rng, n = self.model, self.np_random, self.num_envs
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        alive = np.ones(n, dtype=bool)
        restart = np.flatnonzero(self._autoreset)
        going = np.flatnonzero(~self._autoreset)
        if going.size:
            s, a = self._states[going], acts[going]
            rewards[going] = model.reward[s, a]
            lives = sample_survives(model, s, a, rng)
            alive[going] = lives
            terminated[going] = ~lives
            moved = going[lives]
            if moved.size:
                s_next = self._draw_next(s[lives], a[lives])
                self._states[moved] = s_next
                self._obs[moved] = self._draw_observations(s_next)
            self._elapsed[going] += 1
            if self.max_episode_steps is not None:
                truncated[going] = self._elapsed[going] >= self.max_episode_steps
        if restart.size:
            s0 = self._draw_initial(restart.size)
            self._states[restart] = s0
            self._obs[restart] = self._draw_observations(s0)
            self._elapsed[restart] = 0
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, self._info(alive)

    # -- helpers ----------------------------------------------------------------------------
    def _draw_next(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        tm = self.model.transition_matrix
        rows = states * self.model.n_actions + actions
        return draw_rows(tm.indptr, tm.indices, self.model.transition_cdf, rows,
                         self.np_random.random(rows.size))

    def _draw_observations(self, states: np.ndarray) -> np.ndarray:
        obs = self.model.observations
        if obs is None:
            return states.copy()
        return draw_rows(obs.indptr, obs.indices, self.model.observation_cdf, states,
                         self.np_random.random(states.size))

    def _draw_initial(self, n: int) -> np.ndarray:
        """``n`` draws of s₀ from a block of ``sample_initial`` draws (one call costs O(S), so
        the autoreset takes them from blocks of max(4N, 256), refilled when short; a reset
        discards the block)."""
        if self._initial_pos + n > self._initial_block.size:
            size = max(4 * self.num_envs, 256, n)
            self._initial_block = sample_initial(self.model, size, self.np_random)
            self._initial_pos = 0
        out = self._initial_block[self._initial_pos:self._initial_pos + n]
        self._initial_pos += n
        return out

    def _info(self, alive: np.ndarray) -> dict[str, np.ndarray]:
        mask = np.ones(self.num_envs, dtype=bool)
        return {"state": self._states.copy(), "_state": mask, "alive": alive, "_alive": mask.copy()}

    def _checked_actions(self, actions) -> np.ndarray:
        arr = np.asarray(actions)
        if arr.shape != (self.num_envs,) or not (np.issubdtype(arr.dtype, np.integer)
                                                 and arr.dtype != np.bool_):
            raise InvalidActionError(
                f"`actions` has shape {arr.shape} and dtype {arr.dtype}: expected integers of shape "
                f"({self.num_envs},)")
        bad = (arr < 0) | (arr >= self.model.n_actions)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InvalidActionError(
                f"`actions[{i}]` is {int(arr[i])}: expected an integer in 0 .. {self.model.n_actions - 1}")
        return arr.astype(np.int64, copy=False)

    def _checked_states(self, state) -> np.ndarray:
        arr = np.asarray(state)
        if arr.ndim == 0:
            arr = np.full(self.num_envs, arr)
        if arr.shape != (self.num_envs,) or not np.issubdtype(arr.dtype, np.integer) \
                or arr.dtype == np.bool_:
            raise ValueError(f"`options['state']` is {state!r}: expected an integer or integers of shape "
                             f"({self.num_envs},)")
        bad = (arr < 0) | (arr >= self.model.n_states)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"`options['state'][{i}]` is {int(arr[i])}: expected an integer in "
                             f"0 .. {self.model.n_states - 1}")
        return arr.astype(np.int64)
