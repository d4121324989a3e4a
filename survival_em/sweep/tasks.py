"""The three kinds of sweep as lists of tasks, and what one task computes on a worker.

A sweep is a :class:`SweepSpec`: its kind, the ``config`` every task shares (it defines the
sweep: ``--resume`` refuses a directory written by another config), and the tasks, each a
:class:`Task` with a unique ``key`` and the ``params`` that seed and define it. A task is a
pure function of ``(kind, config, params)``: the same sweep gives the same rows.

The tasks are never listed: :class:`SeedTasks` (a range of seeds) and :class:`GridTasks` (a
product of keyword values) count them by arithmetic (``len``), make task ``i`` on demand
(``tasks[i]``, iteration) and find the index of a key (``position``), so a sweep of 10⁸ tasks
costs nothing until it runs, and then only the batches in flight.

* ``claims``: a task per model ``random:SEED:S,A[,O]`` (the model of ``verify --model``, drawn
  by :func:`~survival_em.worlds.catalog.load_model_spec` from SEED), a row per claim
  (:mod:`survival_em.sweep.claims` defines verdict, residual and value).
* ``grid``: a task per point of the product of ``paper_grid`` keyword values, a row per point:
  the uniform policy's median lifetime, the value-iteration and survival-DP optima and their
  gap, the battery at death (mean) of each optimum, the memory the task traced.
* ``sarsa``: a task per seed of :func:`~survival_em.rl.experiment.run_experiment`, a row per
  checkpoint with the exact scores of the frozen ε-greedy policy.

A task that raises gives rows with verdict ``error`` and the message (:func:`run_batch`),
never the end of the sweep.
"""

from __future__ import annotations

import math
import re
import sys
import tracemalloc
from collections.abc import Sequence
from typing import NamedTuple

from survival_em.sweep.claims import check_model_claims, model_runs, parse_claims

__all__ = ["SweepError", "Task", "SweepSpec", "SeedTasks", "GridTasks", "as_tasks", "parse_range",
           "parse_models", "parse_param", "claims_sweep", "grid_sweep", "sarsa_sweep", "run_batch",
           "error_rows", "grid_task_memory", "MAX_TASKS"]

#: Memory a grid task may use, per model state (bytes) and per state and step of the horizon:
#: the paper grid (196,344 states, T = 100) traced 0.86 GB at its peak (tracemalloc: the model,
#: the two optima's time-varying (T, S) int64 policies, grid_lifetime_stats), 4.4 kB per state of
#: which 16·T bytes are the policies; 4 kB + 32·T bytes per state bounds it with room to spare.
#: Small grids (a 3 × 3 grid with E_max = 4: 9,720 states, 39 MB traced) add fixed costs, so a
#: task is also allowed GRID_BYTES_FIXED.
GRID_BYTES_PER_STATE = 4096
GRID_BYTES_PER_STATE_STEP = 32
GRID_BYTES_FIXED = 64 * 2**20


def grid_task_memory(n_states: int, horizon: int) -> int:
    """The bytes a grid task on ``n_states`` states and horizon ``horizon`` is allowed."""
    return GRID_BYTES_FIXED + n_states * (GRID_BYTES_PER_STATE + GRID_BYTES_PER_STATE_STEP * horizon)


class SweepError(ValueError):
    """A sweep argument that names no sweep (bad range, parameter, directory, cluster)."""


class Task(NamedTuple):
    """One unit of work: a unique ``key`` (a row's identity in ``--resume``) and its params."""

    key: str
    params: dict


class SweepSpec(NamedTuple):
    """kind, the shared ``config`` (JSON), the tasks in row order (a :class:`SeedTasks`,
    :class:`GridTasks` or any sequence of :class:`Task`), the CSV columns, the memory one task
    needs (bytes; 0 when small), checked against the workers' limits, and the most rows one task
    gives (for the memory of the results, checked before the sweep starts)."""

    kind: str
    config: dict
    tasks: Sequence
    columns: tuple
    task_memory: int = 0
    rows_per_task: int = 1


#: The most tasks a sweep may have (a Python ``len``): far beyond what memory allows, which
#: :func:`~survival_em.sweep.engine.plan_sweep` checks; this bound only keeps ``len`` exact.
MAX_TASKS = sys.maxsize


def _check_count(name: str, count: int) -> None:
    if count > MAX_TASKS:
        raise SweepError(f"`{name}` gives {count:,} tasks: more than the {MAX_TASKS:,} a sweep can count")


class _LazyTasks(Sequence):
    """A read-only sequence of :class:`Task` made on demand: ``len`` by arithmetic, ``tasks[i]``
    and iteration make one task at a time, a slice makes the tasks it names, ``position(key)``
    is the index of a key (None when no task has it)."""

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self._make(i) for i in range(*index.indices(self._count))]
        if isinstance(index, bool) or not isinstance(index, int):
            raise TypeError(f"task indices are integers, not {type(index).__name__}")
        i = index + self._count if index < 0 else index
        if not 0 <= i < self._count:
            raise IndexError(f"task {index} of {self._count}")
        return self._make(i)

    def __iter__(self):
        for i in range(self._count):
            yield self._make(i)

    def __contains__(self, task) -> bool:
        if not isinstance(task, tuple) or len(task) != 2:
            return False
        i = self.position(task[0])
        return i is not None and self._make(i) == tuple(task)

    def __repr__(self) -> str:
        return f"<{type(self).__name__}: {self._count:,} tasks>"


class SeedTasks(_LazyTasks):
    """A task per seed of ``seeds`` (a ``range``): key ``template.format(seed)``, params
    ``{"seed": seed}``. ``template`` holds ``{}`` once, e.g. ``"random:{}:3,2"``."""

    def __init__(self, seeds: range, template: str):
        if template.count("{}") != 1:
            raise ValueError(f"`template` is {template!r}: expected one '{{}}'")
        self.seeds, self.template = seeds, template
        self._prefix, self._suffix = template.split("{}")
        self._count = len(seeds)

    def _make(self, i: int) -> Task:
        seed = self.seeds[i]
        return Task(self.template.format(seed), {"seed": seed})

    def position(self, key) -> int | None:
        if not isinstance(key, str) or not key.startswith(self._prefix) or not key.endswith(self._suffix):
            return None
        text = key[len(self._prefix):len(key) - len(self._suffix)]
        if not text.isdigit() or not text.isascii():
            return None
        seed = int(text)
        if seed not in self.seeds or self.template.format(seed) != key:
            return None
        return self.seeds.index(seed)


class GridTasks(_LazyTasks):
    """A task per point of the product of ``grid`` (keyword → values), the last keyword varying
    fastest (``itertools.product``'s order): key ``"k1=v1,k2=v2"`` (values by ``repr``), params
    ``{k1: v1, k2: v2}``. Each keyword's values must differ by ``repr`` (so keys are unique) and
    hold no comma (so a key parts into its keywords)."""

    def __init__(self, grid: dict):
        self.grid = {name: list(values) for name, values in grid.items()}
        self._index = {}
        for name, values in self.grid.items():
            seen = {}
            for j, v in enumerate(values):
                if "," in repr(v):
                    raise SweepError(f"`--param {name}`[{j}] is {v!r}: a comma in a value splits its key")
                if repr(v) in seen:
                    raise SweepError(f"`--param {name}`[{j}] is {v!r}: a repeat of [{seen[repr(v)]}]")
                seen[repr(v)] = j
            self._index[name] = seen
        self._count = math.prod(len(v) for v in self.grid.values())

    def _make(self, i: int) -> Task:
        point = {}
        for name in reversed(self.grid):
            values = self.grid[name]
            i, j = divmod(i, len(values))
            point[name] = values[j]
        params = {name: point[name] for name in self.grid}
        return Task(_point(params), params)

    def position(self, key) -> int | None:
        if not isinstance(key, str):
            return None
        parts = key.split(",") if key else []
        if len(parts) != len(self.grid):
            return None
        i = 0
        for part, (name, values) in zip(parts, self.grid.items(), strict=True):
            given, sep, text = part.partition("=")
            j = self._index[name].get(text)
            if not sep or given != name or j is None:
                return None
            i = i * len(values) + j
        return i


class _ListTasks(_LazyTasks):
    """Tasks given as a list (``SweepSpec(tasks=(Task(…), …))``): keys must be unique."""

    def __init__(self, tasks):
        self._tasks = [Task(*t) for t in tasks]
        self._positions = {}
        for i, t in enumerate(self._tasks):
            if t.key in self._positions:
                raise SweepError(f"task {i} has the key {t.key!r} of task {self._positions[t.key]}")
            self._positions[t.key] = i
        self._count = len(self._tasks)

    def _make(self, i: int) -> Task:
        return self._tasks[i]

    def position(self, key) -> int | None:
        return self._positions.get(key) if isinstance(key, str) else None


def as_tasks(tasks) -> _LazyTasks:
    """``tasks`` as a sequence with ``position(key)``: a :class:`SeedTasks` or :class:`GridTasks`
    as it is, any other sequence of :class:`Task` (or ``(key, params)``) wrapped."""
    return tasks if isinstance(tasks, _LazyTasks) else _ListTasks(tasks)


def parse_range(name: str, text: str) -> range:
    """``"A-B"`` (inclusive) or ``"A"`` → range; :class:`SweepError` names ``name``."""
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", str(text))
    if not m:
        raise SweepError(f"`{name}` is {text!r}: expected A-B or A (integers >= 0)")
    lo, hi = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
    if hi < lo:
        raise SweepError(f"`{name}` is {text!r}: the range ends ({hi}) before it starts ({lo})")
    return range(lo, hi + 1)


def parse_models(text: str) -> tuple[range, tuple[int, ...]]:
    """``random:A-B:S,A[,O]`` → (seeds, sizes)."""
    parts = str(text).split(":")
    if len(parts) != 3 or parts[0] != "random":
        raise SweepError(f"`--models` is {text!r}: expected random:A-B:S,A[,O]")
    seeds = parse_range("--models", parts[1])
    try:
        sizes = tuple(int(x) for x in parts[2].split(","))
    except ValueError:
        raise SweepError(f"`--models` is {text!r}: sizes {parts[2]!r} are not integers") from None
    if len(sizes) not in (2, 3) or min(sizes) < 1:
        raise SweepError(f"`--models` is {text!r}: sizes must be S,A or S,A,O, each >= 1")
    return seeds, sizes


def _positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SweepError(f"`{name}` is {value!r}: expected an integer >= 1")
    return value


def claims_sweep(models: str, horizon: int, iterations: int, claims=("C9", "C11")) -> SweepSpec:
    """A task per model of ``models`` (``random:A-B:S,A[,O]``), a row per claim."""
    seeds, sizes = parse_models(models)
    claims = parse_claims(claims)
    config = {"models": models, "sizes": list(sizes), "horizon": _positive("--horizon", horizon),
              "iterations": _positive("--iterations", iterations), "claims": list(claims)}
    _check_count("--models", seeds.stop - seeds.start)
    tasks = SeedTasks(seeds, "random:{}:" + ",".join(map(str, sizes)))
    return SweepSpec("claims", config, tasks,
                     ("model", "seed", "claim", "verdict", "residual", "value", "message"),
                     rows_per_task=len(claims))


#: Short names the command line accepts for ``paper_grid`` keywords.
GRID_ALIASES = {"poison": "poison_factor", "drift": "b_drift"}
_GRID_INTS = ("width", "height", "battery_max", "battery_start", "decay", "recharge", "battery_bins")
_GRID_REALS = ("optimum", "scale", "poison_factor", "b_drift")


def parse_param(text: str) -> tuple[str, list]:
    """``"poison=0.25,0.5"`` → ``("poison_factor", [0.25, 0.5])`` (a ``paper_grid`` keyword)."""
    name, sep, values = str(text).partition("=")
    name = GRID_ALIASES.get(name.strip(), name.strip())
    if not sep or name not in _GRID_INTS + _GRID_REALS:
        raise SweepError(f"`--param` is {text!r}: expected KEYWORD=V1,V2,… with KEYWORD one of "
                         f"{', '.join(_GRID_INTS + _GRID_REALS)} (or {', '.join(GRID_ALIASES)})")
    out = []
    for i, v in enumerate(values.split(",")):
        try:
            out.append(int(v) if name in _GRID_INTS else float(v))
        except ValueError:
            kind = "an integer" if name in _GRID_INTS else "a number"
            raise SweepError(f"`--param {name}`[{i}] is {v!r}: expected {kind}") from None
    return name, out


def _grid_params(params) -> dict:
    """``[(name, values), …]`` or ``{name: values}`` → an ordered dict; each name once."""
    items = list(params.items() if isinstance(params, dict) else params)
    out: dict = {}
    for name, values in items:
        if name in out:
            raise SweepError(f"`--param {name}` is given twice")
        out[name] = list(values)
    return out


def _grid_states(config: dict) -> int:
    """S of ``paper_grid`` (its docstring: n·n(n − 1)·(E_max + 1)·3), the largest over the points."""
    g = config["grid"]

    def most(name, default):
        return max(g.get(name, [default]))

    n = most("width", 3) * most("height", 3)
    return n * n * (n - 1) * (most("battery_max", 100) + 1) * 3


def grid_sweep(params, horizon: int, max_count: int = 20) -> SweepSpec:
    """A task per point of the product of ``params`` (``paper_grid`` keyword → values)."""
    grid = _grid_params(params)
    config = {"grid": grid, "horizon": _positive("--horizon", horizon),
              "max_count": _positive("--max-count", max_count)}
    _check_count("--param", math.prod(len(v) for v in grid.values()))
    tasks = GridTasks(grid)
    columns = ("point", *grid, "verdict", "n_states", "uniform_median_lifetime", "vi_value",
               "vi_log_survival", "dp_log_survival", "gap", "battery_at_death_dp",
               "battery_at_death_vi", "peak_traced_mb", "message")
    return SweepSpec("grid", config, tasks, columns, grid_task_memory(_grid_states(config), horizon))


def sarsa_sweep(seeds: str, episodes: int, *, eval_every: int | None = None, eval_episodes: int = 1000,
                exact_horizon: int = 200, params=()) -> SweepSpec:
    """A task per seed of ``seeds`` (``A-B``): the paper's experiment on ``paper_grid(**params)``."""
    seed_range = parse_range("--seeds", seeds)
    episodes = _positive("--episodes", episodes)
    items = params.items() if isinstance(params, dict) else params
    grid = _grid_params([(k, v if isinstance(v, list | tuple) else [v]) for k, v in items])
    for name, values in grid.items():
        if len(values) != 1:
            raise SweepError(f"`--param {name}` has {len(values)} values: a sarsa sweep takes one")
    grid = {k: v[0] for k, v in grid.items()}
    config = {"seeds": seeds, "episodes": episodes,
              "eval_every": _positive("--eval-every",
                                        max(1, episodes // 10) if eval_every is None else eval_every),
              "eval_episodes": _positive("--eval-episodes", eval_episodes),
              "exact_horizon": _positive("--exact-horizon", exact_horizon), "grid": grid}
    _check_count("--seeds", seed_range.stop - seed_range.start)
    tasks = SeedTasks(seed_range, "seed={}")
    columns = ("seed", "episodes", "verdict", "median_lifetime", "mean_lifetime", "log_survival",
               "regret_log_survival", "regret_expected_log_reward", "battery_mean",
               "simulated_median_lifetime", "optimum_median_lifetime", "message")
    states = _grid_states({"grid": {k: [v] for k, v in grid.items()}})
    checkpoints = episodes // config["eval_every"] + 2  # 0, e, 2e, …, and the last when apart
    return SweepSpec("sarsa", config, tasks, columns, grid_task_memory(states, config["exact_horizon"]),
                     rows_per_task=checkpoints)


# -- on the worker ---------------------------------------------------------------------------

def _claims_rows(config: dict, params: dict) -> list[dict]:
    from survival_em.worlds.catalog import load_model_spec

    seed, sizes = params["seed"], config["sizes"]
    model = load_model_spec("random", {"seed": seed, "sizes": sizes})
    runs = model_runs(model, config["horizon"], config["iterations"], seed, config["claims"])
    name = f"random:{seed}:{','.join(map(str, sizes))}"
    return [{"model": name, "seed": seed, **r._asdict()}
            for r in check_model_claims(runs, config["claims"])]


def _claims_error(config: dict, params: dict, message: str) -> list[dict]:
    name = f"random:{params['seed']}:{','.join(map(str, config['sizes']))}"
    return [{"model": name, "seed": params["seed"], "claim": c, "verdict": "error", "message": message}
            for c in config["claims"]]


def _grid_rows(config: dict, params: dict) -> list[dict]:
    from survival_em.core.policy import uniform_policy
    from survival_em.mdp.inference import evaluate
    from survival_em.mdp.planning import survival_dp, value_iteration
    from survival_em.rl.lifetime import grid_lifetime_stats
    from survival_em.worlds.grid import paper_grid

    horizon, cap = config["horizon"], config["max_count"]
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    tracemalloc.reset_peak()
    try:
        model = paper_grid(**params)
        uniform = evaluate(model, uniform_policy(model), horizon)
        # the grid's reachable beliefs are point masses (verify row Q6): its MDP optima are its own
        mdp = model.fully_observed()
        vi, dp = value_iteration(mdp, horizon), survival_dp(mdp, horizon)
        vi_eval = evaluate(model, vi.policy, horizon)
        at_death_dp = grid_lifetime_stats(model, dp.policy, horizon, max_count=cap,
                                          progress=False).battery_at_death_mean
        at_death_vi = grid_lifetime_stats(model, vi.policy, horizon, max_count=cap,
                                          progress=False).battery_at_death_mean
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        if started:
            tracemalloc.stop()
    limit = grid_task_memory(model.n_states, horizon)
    verdict, message = "ok", ""
    if peak > limit:  # the stated need was wrong: say so in the row
        verdict, message = "error", f"traced {peak} bytes > the stated {limit} (grid_task_memory)"
    return [{"point": _point(params), **params, "verdict": verdict, "n_states": model.n_states,
             "uniform_median_lifetime": uniform.median_lifetime, "vi_value": vi.value,
             "vi_log_survival": vi_eval.log_survival, "dp_log_survival": dp.log_survival,
             "gap": dp.log_survival - vi_eval.log_survival, "battery_at_death_dp": at_death_dp,
             "battery_at_death_vi": at_death_vi, "peak_traced_mb": peak / 2**20, "message": message}]


def _point(params: dict) -> str:
    return ",".join(f"{k}={v!r}" for k, v in params.items())


def _grid_error(config: dict, params: dict, message: str) -> list[dict]:
    return [{"point": _point(params), **params, "verdict": "error", "message": message}]


def _sarsa_rows(config: dict, params: dict) -> list[dict]:
    from survival_em.rl.experiment import run_experiment
    from survival_em.worlds.grid import paper_grid

    model = paper_grid(**config["grid"])
    res = run_experiment(model, config["episodes"], params["seed"], eval_every=config["eval_every"],
                         eval_episodes=config["eval_episodes"], exact_horizon=config["exact_horizon"],
                         progress=False)
    rows = []
    for cp in res.checkpoints:
        ex = cp.exact
        rows.append({"seed": params["seed"], "episodes": cp.episodes, "verdict": "ok",
                     "median_lifetime": ex.median_lifetime, "mean_lifetime": ex.mean_lifetime,
                     "log_survival": ex.log_survival, "regret_log_survival": ex.regret_log_survival,
                     "regret_expected_log_reward": ex.regret_expected_log_reward,
                     "battery_mean": ex.battery_mean,
                     "simulated_median_lifetime": cp.simulated.median_lifetime,
                     "optimum_median_lifetime": res.optimum.median_lifetime, "message": ""})
    return rows


def _sarsa_error(config: dict, params: dict, message: str) -> list[dict]:
    return [{"seed": params["seed"], "verdict": "error", "message": message}]


_RUNNERS = {"claims": (_claims_rows, _claims_error), "grid": (_grid_rows, _grid_error),
            "sarsa": (_sarsa_rows, _sarsa_error)}


def _clean(row: dict) -> dict:
    """numpy scalars → Python (JSON, CSV); None stays None."""
    out = {}
    for k, v in row.items():
        if hasattr(v, "item"):
            v = v.item()
        out[k] = v
    return out


def run_batch(kind: str, config: dict, tasks) -> list[tuple[str, list[dict]]]:
    """Run ``tasks`` (a list of :class:`Task` or ``(key, params)``) one after the other on this
    process: ``[(key, rows), …]``; a task that raises gives its error rows instead."""
    rows_fn, error_fn = _RUNNERS[kind]
    out = []
    for key, params in tasks:
        try:
            rows = rows_fn(config, params)
        except Exception as exc:  # the row says what went wrong; the sweep goes on
            rows = error_fn(config, params, f"{type(exc).__name__}: {exc}")
        out.append((key, [_clean(r) for r in rows]))
    return out


def error_rows(kind: str, config: dict, params: dict, message: str) -> list[dict]:
    """The rows of a task that could not run (verdict ``error``, the message)."""
    return [_clean(r) for r in _RUNNERS[kind][1](config, params, message)]
