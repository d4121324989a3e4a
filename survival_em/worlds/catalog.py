"""Models by name: the specs that ``--model`` of every command line takes.

* ``paper-grid``: the paper's grid world with the defaults
  (:func:`~survival_em.worlds.grid.paper_grid`);
* ``random:SEED[:S,A[,O]]``: the seeded model of
  :func:`~survival_em.worlds.random_models.random_model` (S = 5, A = 3 by default; SEED >= 0,
  each size >= 1; it is built dense, so :func:`load_model_spec` first checks that the
  ``(A, S, S)`` draw fits in memory);
* ``gym:ID[:KEY=VALUE,...]``: a Gymnasium environment with an exact ``P`` table (toy text:
  ``gym:FrozenLake-v1``, ``gym:FrozenLake-v1:map=8x8,slippery=0``, ``gym:CliffWalking-v1``)
  through :func:`~survival_em.formats.gymnasium.from_gymnasium`; the keywords go to
  ``gymnasium.make`` (``map`` is FrozenLake's ``map_name``, or its rows joined by ``/`` as
  ``desc``; ``slippery`` is ``is_slippery``; ``true``/``false`` and numbers are read as such).
  Which transitions kill is the ``--death RULE`` option (:data:`DEATH_RULES`), never guessed:
  ``holes`` by default for FrozenLake, ``cliff`` for CliffWalking, and any other environment
  needs ``--death``. Gymnasium is optional (``pip install 'survival-em[env]'``);
* a path: a model file of any format :func:`survival_em.formats.load` reads (``.npz``,
  ``.POMDP``, PRISM, JANI, DRN), with the options of :func:`add_model_file_arguments`
  (``--format``, ``--renormalize``, ``--death-label``, ``--survival-reward``, ``--constants``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.resources import check_memory, estimate_dense_build, estimate_run_memory
from survival_em.formats import FORMATS, FormatError, load

__all__ = ["ModelSpecError", "parse_model_spec", "load_model_spec", "add_model_file_arguments",
           "model_file_options", "parse_death_rule", "death_rule_arg", "DEATH_RULES"]


#: The default paper grid's build: S = 196,344, A = 5, nnz = 8,900,928 transitions and one
#: observation per state, as :func:`~survival_em.core.resources.estimate_run_memory` of T = 0.
PAPER_GRID_BUILD = estimate_run_memory(196_344, 5, 0, 8_900_928, 196_344)


class ModelSpecError(ValueError):
    """A model spec that names no model."""


#: ``--death RULE`` of a ``gym:ID`` model: which transitions (s, a) → s' kill (survival 0).
DEATH_RULES = {
    "holes": "entering a state whose map letter is H (FrozenLake's `desc`)",
    "cliff": "a transition with reward -100 (CliffWalking's cliff)",
    "terminated": "a transition with terminated=True and reward <= 0, except the self-loops of a "
                  "state whose every transition is a terminated self-loop (the episode ended there)",
    "states:I,J,...": "entering one of these states",
}
#: The default ``--death`` by environment name (the id without namespace and version).
DEFAULT_DEATH = {"FrozenLake": "holes", "CliffWalking": "cliff"}
#: Short keywords of ``gym:ID:KEY=VALUE``: FrozenLake's ``map_name`` and ``is_slippery``.
GYM_ALIASES = {"map": "map_name", "slippery": "is_slippery"}
_GYM_BOOLEANS = {"is_slippery"}


def parse_model_spec(spec: str) -> tuple[str, dict]:
    """``(kind, options)`` of a spec: ``("paper-grid", {})``, ``("random", {"seed", "sizes"})``,
    ``("gym", {"id", "kwargs", "spec"})`` or ``("file", {"path"})``; :class:`ModelSpecError`
    names what is wrong."""
    if spec == "paper-grid":
        return "paper-grid", {}
    if spec.startswith("gym:"):
        return "gym", _parse_gym(spec)
    if spec.startswith("random:"):
        parts = spec.split(":")
        try:
            seed = int(parts[1])
            sizes = [int(x) for x in parts[2].split(",")] if len(parts) > 2 else [5, 3]
        except (ValueError, IndexError):
            raise ModelSpecError(
                f"`--model` {spec!r}: expected random:SEED or random:SEED:S,A[,O]") from None
        if len(sizes) not in (2, 3) or min(sizes) < 1 or len(parts) > 3:
            raise ModelSpecError(f"`--model` {spec!r}: sizes must be S,A or S,A,O, each >= 1")
        if seed < 0:
            raise ModelSpecError(f"`--model` {spec!r}: the seed is {seed}; expected SEED >= 0")
        return "random", {"seed": seed, "sizes": sizes}
    if not Path(spec).is_file():
        raise ModelSpecError(
            f"`--model` {spec!r}: not 'paper-grid', 'random:SEED', 'gym:ID' or an existing model file")
    return "file", {"path": spec}


def _gym_value(key: str, text: str):
    """A ``gym:ID:KEY=VALUE`` value: ``true``/``false``, an int, a float, else the text; 0/1 of
    a boolean keyword (``slippery=0``) as a bool."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for cast in (int, float):
        try:
            value = cast(text)
        except ValueError:
            continue
        return bool(value) if key in _GYM_BOOLEANS and value in (0, 1) else value
    return text


def _parse_gym(spec: str) -> dict:
    env_id, kwargs = spec[len("gym:"):], {}
    head, sep, tail = env_id.rpartition(":")
    if sep and "=" in tail:  # an id may hold ':' itself (gymnasium's module:Env-v0)
        env_id = head
        for item in tail.split(","):
            key, eq, text = (x.strip() for x in item.partition("="))
            if not eq or not key.isidentifier():
                raise ModelSpecError(f"`--model` {spec!r}: {item!r} is not KEY=VALUE")
            key = GYM_ALIASES.get(key, key)
            if key == "map_name" and "/" in text:  # FrozenLake's own map, its rows joined by '/'
                key, value = "desc", text.split("/")
            else:
                value = _gym_value(key, text)
            if key in kwargs:
                raise ModelSpecError(f"`--model` {spec!r}: {key!r} is given twice")
            kwargs[key] = value
    if not env_id:
        raise ModelSpecError(f"`--model` {spec!r}: expected gym:ID[:KEY=VALUE,...], e.g. "
                             "gym:FrozenLake-v1:map=8x8,slippery=0")
    return {"id": env_id, "kwargs": kwargs, "spec": spec}


def parse_death_rule(text: str) -> tuple[str, tuple[int, ...]]:
    """``--death``: ``(rule, states)``, ``states`` set for ``states:I,J,...`` only (one of
    :data:`DEATH_RULES`); :class:`ModelSpecError` names what is wrong."""
    if text in ("holes", "cliff", "terminated"):
        return text, ()
    if text.startswith("states:"):
        try:
            states = tuple(int(x) for x in text[len("states:"):].split(","))
        except ValueError:
            states = ()
        if states and min(states) >= 0:
            return "states", states
        raise ModelSpecError(f"`--death` {text!r}: expected states:I,J,... with integers >= 0")
    raise ModelSpecError(f"`--death` {text!r}: expected holes, cliff, terminated or states:I,J,...")


def death_rule_arg(text: str) -> str:
    """``--death``: the rule as given, once :func:`parse_death_rule` accepts it; else exit 2."""
    try:
        parse_death_rule(text)
    except ModelSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_model_file_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a ``--model PATH``: the reader and what it needs to know."""
    group = parser.add_argument_group("model files (--model PATH)")
    group.add_argument("--format", choices=sorted(FORMATS),
                       help="force the reader (default: by suffix, then by content)")
    group.add_argument("--renormalize", action="store_true",
                       help=".POMDP: rescale rows rounded in the file (off by <= 1e-4); the "
                            "largest correction is recorded in the model's metadata")
    group.add_argument("--death-label", metavar="LABEL",
                       help="PRISM/JANI/DRN: reaching a state with this label is death")
    group.add_argument("--survival-reward", metavar="NAME",
                       help="PRISM/JANI/DRN: the reward structure holding p(s, a)")
    group.add_argument("--constants", metavar="N=V,...", help="PRISM: undefined constants")
    gym = parser.add_argument_group("Gymnasium models (--model gym:ID[:KEY=VALUE,...])")
    gym.add_argument("--death", type=death_rule_arg, metavar="RULE",
                     help="which transitions kill: holes (entering a map letter H), cliff (reward "
                          "-100), terminated (terminated=True with reward <= 0), states:I,J,... "
                          "(entering these); default holes for FrozenLake, cliff for "
                          "CliffWalking, required for any other environment")


def model_file_options(args: argparse.Namespace) -> dict:
    """The keyword options of :func:`~survival_em.formats.load` set on the command line."""
    out = {"format": getattr(args, "format", None)}
    if getattr(args, "renormalize", False):
        out["renormalize"] = True
    for key in ("death_label", "survival_reward", "constants", "death"):
        if getattr(args, key, None) is not None:
            out[key] = getattr(args, key)
    return out


def load_model_spec(kind: str, opts: dict, *, max_memory: float | None = None,
                    **file_options) -> SurvivalModel:
    """The model that :func:`parse_model_spec` described.

    ``file_options`` go to :func:`~survival_em.formats.load` for a path (and must be empty
    otherwise), except ``death``: the ``--death`` rule of a ``gym:ID`` model (one of
    :data:`DEATH_RULES`; default by the environment's name), refused for any other kind.
    ``max_memory`` bounds the bytes a random model's or a Gymnasium table's dense build or an
    ``.npz`` file's arrays may take (default: the memory available; ``math.inf``: no bound).
    Raises :class:`~survival_em.core.resources.MemoryLimitError` (a model too large to build),
    :class:`~survival_em.core.errors.ModelFileError` (a file that cannot be read or is too large),
    :class:`ModelSpecError` (a Gymnasium environment that cannot be made, a death rule that does
    not apply to it, gymnasium not installed).

    A ``gym:ID`` model records ``spec``, ``gym_kwargs``, ``death_rule`` and
    ``death_transitions`` (how many (s, a, s') outcomes of ``P`` the rule kills) in its metadata.
    """
    death = file_options.pop("death", None)
    file_options = {k: v for k, v in file_options.items() if v is not None}
    if death is not None and kind != "gym":
        raise ModelSpecError(f"`--death` {death!r} applies to gym:ID models only")
    if kind != "file" and file_options:
        raise FormatError(f"`--model` {kind}: the options {sorted(file_options)} apply to a model "
                          "file only")
    if kind == "gym":
        return _load_gym(opts, death, max_memory)
    if kind == "paper-grid":
        from survival_em.worlds.grid import paper_grid

        check_memory(PAPER_GRID_BUILD, max_memory, "building paper-grid")
        return paper_grid()
    if kind == "random":
        from survival_em.worlds.random_models import random_model

        sizes = opts["sizes"]
        check_memory(estimate_dense_build(*sizes), max_memory,
                     f"building random:{opts['seed']}:{','.join(map(str, sizes))}")
        return random_model(opts["seed"], sizes[0], sizes[1],
                            sizes[2] if len(sizes) == 3 else None)
    try:
        # every reader checks the memory a file asks for before it allocates (same budget)
        file_options["max_bytes"] = max_memory
        return load(opts["path"], **file_options)
    except ImportError as err:  # stormpy or another optional reader is missing
        raise FormatError(f"`--model` {opts['path']!r}: {err}") from None


def _default_death(env_id: str, spec: str) -> str:
    base = env_id.split("/")[-1].split(":")[-1].rsplit("-v", 1)[0]
    if base not in DEFAULT_DEATH:
        raise ModelSpecError(f"`--model` {spec!r}: say which transitions kill with `--death` "
                             f"holes|cliff|terminated|states:I,J,... (no default for {base})")
    return DEFAULT_DEATH[base]


def _terminal_states(table, n_states: int, n_actions: int) -> set[int]:
    """The states whose every transition is a terminated self-loop (toy text's ended episodes)."""
    out = set()
    for s in range(n_states):
        try:
            rows = [table[s][a] for a in range(n_actions)]
            if all(int(item[1]) == s and bool(item[3]) for row in rows for item in row):
                out.add(s)
        except (KeyError, IndexError, TypeError, ValueError):
            continue  # a malformed table: from_gymnasium names the entry
    return out


def _death_test(rule: str, states: tuple[int, ...], raw, n_states: int, n_actions: int, spec: str):
    """``death(s, a, s', reward, terminated) -> bool`` of a rule of :data:`DEATH_RULES`."""
    if rule == "holes":
        desc = getattr(raw, "desc", None)
        letters = [] if desc is None else [x.decode() if isinstance(x, bytes) else str(x)
                                           for x in np.asarray(desc).ravel()]
        if len(letters) != n_states:
            raise ModelSpecError(f"`--death holes` needs a map of {n_states} letters (FrozenLake's "
                                 f"`desc`); {spec!r} has none: use `--death` states:I,J,... or "
                                 "terminated")
        dead = {s for s, letter in enumerate(letters) if letter == "H"}
        return lambda s, a, s_next, reward, terminated: s_next in dead
    if rule == "cliff":
        return lambda s, a, s_next, reward, terminated: reward == -100
    if rule == "terminated":
        ended = _terminal_states(raw.P, n_states, n_actions)
        return lambda s, a, s_next, reward, terminated: (bool(terminated) and reward <= 0
                                                         and s not in ended)
    if max(states) >= n_states:
        raise ModelSpecError(f"`--death` states:{','.join(map(str, states))}: state {max(states)} "
                             f"is not in 0 .. {n_states - 1} of {spec!r}")
    dead = set(states)
    return lambda s, a, s_next, reward, terminated: s_next in dead


def _load_gym(opts: dict, death: str | None, max_memory) -> SurvivalModel:
    """The survival MDP of a ``gym:ID`` spec under a ``--death`` rule (default by name)."""
    spec = opts["spec"]
    try:
        import gymnasium
    except ImportError:
        raise ModelSpecError(f"`--model` {spec!r} needs gymnasium: pip install "
                             "'survival-em[env]'") from None
    from survival_em.formats.gymnasium import from_gymnasium

    try:
        env = gymnasium.make(opts["id"], **opts["kwargs"])
    except Exception as exc:  # any constructor's error: an unknown id, keyword or value
        raise ModelSpecError(f"`--model` {spec!r}: gymnasium cannot make it "
                             f"({type(exc).__name__}: {exc})") from None
    try:
        rule = death if death is not None else _default_death(opts["id"], spec)
        name, states = parse_death_rule(rule)
        raw = env.unwrapped
        n_s = getattr(raw.observation_space, "n", None)
        n_a = getattr(raw.action_space, "n", None)
        if n_s is None or n_a is None or getattr(raw, "P", None) is None:
            raise ModelSpecError(f"`--model` {spec!r}: not a toy-text environment (expected "
                                 "Discrete spaces and an exact `P` table)")
        n_s, n_a = int(n_s), int(n_a)
        check_memory(estimate_dense_build(n_s, n_a), max_memory, f"building {spec}")
        test = _death_test(name, states, raw, n_s, n_a, spec)
        kills = [0]

        def counted(*transition) -> bool:
            hit = bool(test(*transition))
            kills[0] += hit
            return hit

        model = from_gymnasium(env, death=counted)
    finally:
        env.close()
    meta = {**model.metadata, "spec": spec, "gym_kwargs": opts["kwargs"], "death_rule": rule,
            "death_transitions": kills[0]}
    return SurvivalModel(model.transition_matrix, model.survival, model.initial, model.observations,
                         state_labels=model.state_labels, action_labels=model.action_labels,
                         observation_labels=model.observation_labels, metadata=meta)
