"""Models by name: the specs that ``--model`` of every command line takes.

* ``paper-grid``: the paper's grid world with the defaults
  (:func:`~survival_em.worlds.grid.paper_grid`);
* ``random:SEED[:S,A[,O]]``: the seeded model of
  :func:`~survival_em.worlds.random_models.random_model` (S = 5, A = 3 by default; SEED >= 0,
  each size >= 1; it is built dense, so :func:`load_model_spec` first checks that the
  ``(A, S, S)`` draw fits in memory);
* a path: a model file of any format :func:`survival_em.formats.load` reads (``.npz``,
  ``.POMDP``, PRISM, JANI, DRN), with the options of :func:`add_model_file_arguments`
  (``--format``, ``--renormalize``, ``--death-label``, ``--survival-reward``, ``--constants``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from survival_em.core.model import SurvivalModel
from survival_em.core.resources import check_memory, estimate_dense_build, estimate_run_memory
from survival_em.formats import FORMATS, FormatError, load
from survival_em.formats.load import detect_format

__all__ = ["ModelSpecError", "parse_model_spec", "load_model_spec", "add_model_file_arguments",
           "model_file_options"]


#: The default paper grid's build: S = 196,344, A = 5, nnz = 8,900,928 transitions and one
#: observation per state, as :func:`~survival_em.core.resources.estimate_run_memory` of T = 0.
PAPER_GRID_BUILD = estimate_run_memory(196_344, 5, 0, 8_900_928, 196_344)


class ModelSpecError(ValueError):
    """A model spec that names no model."""


def parse_model_spec(spec: str) -> tuple[str, dict]:
    """``(kind, options)`` of a spec: ``("paper-grid", {})``, ``("random", {"seed", "sizes"})``
    or ``("file", {"path"})``; :class:`ModelSpecError` names what is wrong."""
    if spec == "paper-grid":
        return "paper-grid", {}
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
            f"`--model` {spec!r}: not 'paper-grid', 'random:SEED' or an existing model file")
    return "file", {"path": spec}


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


def model_file_options(args: argparse.Namespace) -> dict:
    """The keyword options of :func:`~survival_em.formats.load` set on the command line."""
    out = {"format": getattr(args, "format", None)}
    if getattr(args, "renormalize", False):
        out["renormalize"] = True
    for key in ("death_label", "survival_reward", "constants"):
        if getattr(args, key, None) is not None:
            out[key] = getattr(args, key)
    return out


def load_model_spec(kind: str, opts: dict, *, max_memory: float | None = None,
                    **file_options) -> SurvivalModel:
    """The model that :func:`parse_model_spec` described.

    ``file_options`` go to :func:`~survival_em.formats.load` for a path (and must be empty
    otherwise). ``max_memory`` bounds the bytes a random model's dense build or an ``.npz``
    file's arrays may take (default: the memory available; ``math.inf``: no bound). Raises
    :class:`~survival_em.core.resources.MemoryLimitError` (a random model too large to build),
    :class:`~survival_em.core.errors.ModelFileError` (a file that cannot be read or is too large).
    """
    file_options = {k: v for k, v in file_options.items() if v is not None}
    if kind != "file" and file_options:
        raise FormatError(f"`--model` {kind}: the options {sorted(file_options)} apply to a model "
                          "file only")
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
        if (file_options.get("format") or detect_format(Path(opts["path"]))) == "npz":
            file_options["max_bytes"] = max_memory
        return load(opts["path"], **file_options)
    except ImportError as err:  # stormpy or another optional reader is missing
        raise FormatError(f"`--model` {opts['path']!r}: {err}") from None
