"""Command-line checks shared by every survival_em command (verify, rl): before any work.

Each helper exits 2 through ``parser.error`` with a message naming the option: an output file
or folder that cannot be written, a ``--model`` that cannot be read or built, a run whose
memory estimate (:func:`survival_em.core.resources.estimate_run_memory`) exceeds
``--max-memory`` (default: the memory available).
"""

from __future__ import annotations

import argparse

from survival_em.core.atomic import output_problem
from survival_em.core.errors import HorizonError, ModelError
from survival_em.core.model import SurvivalModel
from survival_em.core.resources import check_memory, estimate_run_memory, parse_size
from survival_em.worlds.catalog import ModelSpecError, load_model_spec, parse_model_spec

__all__ = ["int_arg", "model_spec_arg", "max_memory_arg", "preflight", "load_checked",
           "check_run_memory", "MAX_MEMORY_HELP", "MODEL_SPEC_HELP"]

MAX_MEMORY_HELP = ("refuse (exit 2) a run whose memory estimate exceeds SIZE, e.g. 8G "
                   "(default: the memory available); 'unlimited' insists")
#: What a ``--model`` spec may be (:func:`~survival_em.worlds.catalog.parse_model_spec`).
MODEL_SPEC_HELP = ("a model file (.npz, .POMDP, PRISM, JANI, DRN), paper-grid, "
                   "random:SEED[:S,A[,O]], or gym:ID[:KEY=VALUE,...] (a Gymnasium toy-text "
                   "environment; --death says which transitions kill)")


def int_arg(flag: str, minimum: int = 1):
    """An argparse ``type`` for an integer option ``flag`` ≥ ``minimum``; bad values exit 2."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"`{flag}` {text!r}: expected an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"`{flag}` {value}: expected >= {minimum}")
        return value
    return parse


def model_spec_arg(spec: str) -> tuple[str, dict]:
    """``--model``: :func:`~survival_em.worlds.catalog.parse_model_spec` (``paper-grid``,
    ``random:SEED[:S,A[,O]]``, ``gym:ID[:KEY=VALUE,...]`` or a path); bad specs exit 2."""
    try:
        return parse_model_spec(spec)
    except ModelSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def max_memory_arg(text: str) -> float:
    """``--max-memory``: a size (512M, 8G) or 'unlimited'; bad sizes exit 2."""
    try:
        return parse_size(text)
    except HorizonError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def preflight(parser: argparse.ArgumentParser, *, files=(), folders=(), mkdir: bool = False) -> None:
    """Exit 2 (``parser.error``) unless every output file and folder can be written.

    ``files`` and ``folders`` are ``(flag, path)`` pairs (a None path is skipped); ``mkdir``:
    the files' folders are created as needed, so they need only be creatable."""
    checks = [(f, p, False) for f, p in files] + [(f, p, True) for f, p in folders]
    for flag, path, folder in checks:
        if path is not None:
            problem = output_problem(path, folder=folder, mkdir=mkdir)
            if problem:
                parser.error(f"`{flag}` {problem}")


def load_checked(parser: argparse.ArgumentParser, kind: str, opts: dict, max_memory,
                 **file_options):
    """The model of ``--model`` (``file_options``: the reader's, for a path); unreadable input
    or a build that cannot fit exits 2."""
    try:
        return load_model_spec(kind, opts, max_memory=max_memory, **file_options)
    except (ModelError, HorizonError, ModelSpecError) as exc:
        parser.error(str(exc))


def check_run_memory(parser: argparse.ArgumentParser, model: SurvivalModel, horizon: int,
                     max_memory, what: str) -> None:
    """Exit 2 when the estimate of :func:`~survival_em.core.resources.estimate_run_memory`
    exceeds ``--max-memory`` (default: the memory available)."""
    obs = 0 if model.observations is None else model.observations.nnz
    estimate = estimate_run_memory(model.n_states, model.n_actions, horizon,
                                   model.transition_matrix.nnz, obs)
    try:
        check_memory(estimate, max_memory, what)
    except HorizonError as exc:
        parser.error(str(exc))
