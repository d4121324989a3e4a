"""``survival-em COMMAND ...``: one entry point for the command-line tools.

``solve`` is :func:`survival_em.cli.solve.main`; ``verify``, ``groundtruth`` and ``sweep`` hand the
rest of the command line to :func:`survival_em.verify.cli.main`,
:func:`survival_em.rl.groundtruth.main` and :func:`survival_em.sweep.cli.main` (the same as
``python -m survival_em.verify``, ``python -m survival_em.rl.groundtruth`` and
``python -m survival_em.sweep``). Each command's exit status is returned; a missing or unknown
command exits 2 with one line on stderr.
"""

from __future__ import annotations

import argparse
import sys

from survival_em import __version__
from survival_em.cli.solve import OneLineParser

__all__ = ["COMMANDS", "main"]


def _solve(argv: list[str]) -> int:
    from survival_em.cli.solve import main as solve

    return solve(argv)


def _verify(argv: list[str]) -> int:
    from survival_em.verify.cli import main as verify

    return verify(argv)


def _groundtruth(argv: list[str]) -> int:
    from survival_em.rl.groundtruth import main as groundtruth

    return groundtruth(argv)


def _sweep(argv: list[str]) -> int:
    from survival_em.sweep.cli import main as sweep

    return sweep(argv)


#: Each command: (what it does, the function given the rest of the command line).
COMMANDS = {
    "solve": ("the exact optimum of a model over horizon T, in plain words", _solve),
    "verify": ("check the paper's claims on a model (python -m survival_em.verify)", _verify),
    "groundtruth": ("write a model's exact ground truth for RL agents "
                    "(python -m survival_em.rl.groundtruth)", _groundtruth),
    "sweep": ("sweeps on Dask: claims, grid parameters, Sarsa seeds (python -m survival_em.sweep)",
              _sweep),
}


def _parser() -> OneLineParser:
    lines = "\n".join(f"  {name:<12} {what}" for name, (what, _) in COMMANDS.items())
    parser = OneLineParser(
        prog="survival-em", usage="survival-em COMMAND [ARGS ...]",
        description=f"commands:\n{lines}\n\n'survival-em COMMAND --help' for each one's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"survival-em {__version__}")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``survival-em COMMAND ARGS``; returns the command's exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    if not argv:
        parser.error(f"expected a command: {', '.join(COMMANDS)}")
    if argv[0] not in COMMANDS:
        if argv[0].startswith("-"):
            parser.parse_args(argv[:1])  # --help, --version; anything else is an error
        parser.error(f"`COMMAND` {argv[0]!r}: expected one of {', '.join(COMMANDS)}")
    return COMMANDS[argv[0]][1](argv[1:])
