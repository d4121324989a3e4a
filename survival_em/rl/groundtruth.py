"""``python -m survival_em.rl.groundtruth``: write a model's ground truth to a file.

The command line over :func:`~survival_em.rl.groundtruth_file.write_ground_truth`; its
options and the file layout are in the docstring of :mod:`survival_em.rl.groundtruth_file`.
On a POMDP, ``--pomdp`` also writes ``FILE.pomdp.npz``
(:mod:`survival_em.rl.policy_graph_file`): for both objectives the history-dependent optimum
over observation-based policies (:func:`~survival_em.pomdp.optimum.pomdp_optimum`, exact by
alpha vectors where they reach, else a certified bracket; ``--pomdp-method``) as a policy
graph that :class:`~survival_em.pomdp.policy_graph.GraphAgent` runs from observations; the
vi_*/survival_dp optima of ``FILE`` plan on the hidden state, so they bound an
observation-based agent only from above. Progress: one line per stage (a live bar on a
terminal, a line every 10 s otherwise; none with ``--quiet``), the convention of
:mod:`survival_em.core.progress`.
Exit status 0 on success, 2 on bad usage or bad input: a model that cannot be read, an output
path that cannot be written (``--out`` and ``FILE.json``), a run whose memory estimate exceeds
``--max-memory`` (default: the memory available), all checked before any work starts.
"""

from __future__ import annotations

import argparse
import math
import sys
import zipfile
from pathlib import Path

import numpy as np

from survival_em import __version__
from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.progress import progress
from survival_em.mdp.discounted import DEFAULT_DISCOUNT
from survival_em.pomdp.memoryless_opt import DEFAULT_GTOL
from survival_em.pomdp.optimum import AUTO_MAX_VECTORS, AUTO_TIME_LIMIT
from survival_em.rl.groundtruth_file import read_ground_truth, sidecar_path, write_ground_truth
from survival_em.rl.policy_graph_file import pomdp_graph_path, read_policy_graphs, write_policy_graphs
from survival_em.rl.reference import (
    _as_memoryless,
    ground_truth,
    with_best_memoryless,
)
from survival_em.worlds.catalog import (
    add_model_file_arguments,
    model_file_options,
)
from survival_em.worlds.cli_args import (
    MAX_MEMORY_HELP,
    check_run_memory,
    int_arg,
    load_checked,
    max_memory_arg,
    model_spec_arg,
    preflight,
)

__all__ = [
    "main",
]

# -- the command line ----------------------------------------------------------------------------

#: ``--memoryless-maxiter``'s default: the inner L-BFGS-B iterations of each gradient-EM step.
DEFAULT_MEMORYLESS_MAXITER = 100
#: ``--memoryless-method``'s choices: the log P optimisers of
#: :mod:`survival_em.pomdp.memoryless_opt`, and "gradient-em" (parametric Algorithm 1, T·J_T).
MEMORYLESS_METHODS = ("mirror", "squarem", "em", "lbfgs", "gradient-em")
#: ``--memoryless-method``'s default: the fastest to a KKT point of log P on the paper grid
#: (benchmarks/bench_memoryless.py).
DEFAULT_MEMORYLESS_METHOD = "mirror"


def _gtol(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"`--memoryless-gtol` {text!r}: expected a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"`--memoryless-gtol` {value!r}: expected a finite number >= 0")
    return value


def _discount(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"`--discount` {text!r}: expected a number") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"`--discount` {value!r}: expected 0 < γ < 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m survival_em.rl.groundtruth",
        description="Write the exact optimal policies of a survival model, with their values and "
                    "survival curves, as FILE (.npz) and FILE.json (layout: the module docstring).")
    parser.add_argument("--model", type=model_spec_arg, default=("paper-grid", {}),
                        help="paper-grid (default), random:SEED[:S,A[,O]], or a model file "
                             "(.npz, .POMDP, PRISM, JANI, DRN)")
    parser.add_argument("--horizon", type=int_arg("--horizon"), required=True, help="horizon T >= 1")
    parser.add_argument("--discount", type=_discount, default=DEFAULT_DISCOUNT,
                        help=f"discount γ of the discounted optimum (default {DEFAULT_DISCOUNT})")
    parser.add_argument("--out", type=Path, required=True, metavar="FILE",
                        help="the .npz to write; FILE.json is written next to it")
    parser.add_argument("--max-memory", type=max_memory_arg, metavar="SIZE", help=MAX_MEMORY_HELP)
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    memoryless = parser.add_mutually_exclusive_group()
    memoryless.add_argument(
        "--memoryless-em", type=int_arg("--memoryless-em"), metavar="K",
        help="also store the best memoryless policy found by at most K iterations of "
             "--memoryless-method from the uniform policy (a local optimum: a lower bound on the "
             "best memoryless value; the KKT residual is recorded)")
    memoryless.add_argument(
        "--memoryless-policy", type=Path, metavar="POLICY.npy",
        help="also store this memoryless policy: an (O, A) probability or (O,) action array")
    parser.add_argument(
        "--memoryless-maxiter", type=int_arg("--memoryless-maxiter"), metavar="N",
        help="inner L-BFGS-B iterations per gradient-EM step, with --memoryless-em and "
             f"--memoryless-method gradient-em (default {DEFAULT_MEMORYLESS_MAXITER})")
    parser.add_argument(
        "--memoryless-method", choices=MEMORYLESS_METHODS, metavar="METHOD",
        help="the search of --memoryless-em: " + ", ".join(MEMORYLESS_METHODS) +
             f" (default {DEFAULT_MEMORYLESS_METHOD}: safeguarded mirror ascent on "
             "log P(Ā_T); gradient-em: parametric Algorithm 1 on T·J_T)")
    parser.add_argument(
        "--memoryless-gtol", type=_gtol, metavar="GAP",
        help="stop --memoryless-em once the KKT residual (Frank–Wolfe gap of log P) is <= GAP "
             f"(default {DEFAULT_GTOL:g}; not with gradient-em)")
    parser.add_argument(
        "--pomdp", action="store_true",
        help="also write FILE.pomdp.npz: the optimal observation-based policy of a POMDP for both "
             "objectives as a policy graph, with its exact values (or a certified [lower, upper])")
    parser.add_argument(
        "--pomdp-method", choices=POMDP_METHODS, metavar="METHOD",
        help="with --pomdp: auto (default: alpha vectors, the bounds past "
             f"{AUTO_MAX_VECTORS} vectors per face or {AUTO_TIME_LIMIT:g} s), alpha (exact or "
             "fail), bounds (point-based lower bound, sawtooth-tightened fast informed upper bound)")
    parser.add_argument("--version", action="version", version=f"survival-em {__version__}")
    add_model_file_arguments(parser)
    return parser


#: ``--pomdp-method``'s choices (:func:`survival_em.pomdp.optimum.pomdp_optimum`).
POMDP_METHODS = ("auto", "alpha", "bounds")
#: ``--pomdp`` refuses a model whose planning form would hold more index entries than this
#: (one (S, S) CSR block per action and observation: A·O·(S + 1) row pointers).
POMDP_MAX_BLOCK_ENTRIES = 200_000_000


def _pomdp_optima(parser, model: SurvivalModel, horizon: int, method: str) -> dict:
    """:func:`~survival_em.pomdp.optimum.pomdp_optimum` for both objectives; bad usage exits 2."""
    from survival_em.pomdp.alpha import AlphaVectorsTooLarge
    from survival_em.pomdp.belief_space import BeliefSpaceTooLarge
    from survival_em.pomdp.optimum import pomdp_optimum

    try:
        return {obj: pomdp_optimum(model, horizon, obj, method=method,
                                   time_limit=None if method == "alpha" else AUTO_TIME_LIMIT)
                for obj in ("expected_log_reward", "log_survival")}
    except (AlphaVectorsTooLarge, BeliefSpaceTooLarge) as exc:
        parser.error(f"`--pomdp-method alpha` at `--horizon` {horizon}: {exc}")


def _pomdp_summary(header: dict, path: Path) -> str:
    lines = [f"{path}: the optimum over observation-based policies (T = {header['horizon']})",
             f"{'objective':<20} {'lower':>14} {'upper':>14} {'exact':>6} {'nodes':>8}"]
    for obj, e in header["objectives"].items():
        lines.append(f"{obj:<20} {e['lower']:>14.6f} {e['upper']:>14.6f} {str(e['exact']):>6} "
                     f"{e['nodes']:>8}")
    return "\n".join(lines)


def _summary(header: dict, path: Path) -> str:
    lines = [f"{path}: T = {header['horizon']}, γ = {header['discount']}, "
             f"S = {header['model']['n_states']}, model hash {header['model']['hash']['value'][:16]}…",
             f"{'policy':<15} {'T·J_T':>14} {'log P(Ā_T)':>14} {'discounted':>14} {'median':>7}"]
    for name, entry in header["policies"].items():
        if entry is None:
            continue
        v = entry["values"]
        median = "-" if v["median_lifetime"] is None else str(v["median_lifetime"])
        lines.append(f"{name:<15} {v['expected_log_reward']:>14.6f} {v['log_survival']:>14.6f} "
                     f"{v['discounted_value']:>14.6f} {median:>7}")
        if entry.get("method"):
            lines.append(f"  ({entry['method']})")
    grid = header["model"].get("metadata", {}).get("builder") == "paper_grid"  # Q6: point masses
    if not header["model"].get("fully_observed", True) and not grid:
        lines.append("note: a POMDP: vi_*, survival_dp are the fully observed (hidden-state) "
                     "optima, upper bounds\n      on an agent that sees observations only "
                     "(best_memoryless: --memoryless-em; its optimum: --pomdp)")
    return "\n".join(lines)


def _load_memoryless_policy(parser: argparse.ArgumentParser, model: SurvivalModel, path: Path):
    """Read and validate ``--memoryless-policy``; bad usage exits 2."""
    try:
        loaded = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # a damaged .npz
        parser.error(f"`--memoryless-policy` {str(path)!r} is not a readable .npy array "
                     f"({type(exc).__name__}: {exc})")
    if not isinstance(loaded, np.ndarray):
        loaded.close()
        parser.error(f"`--memoryless-policy` {str(path)!r} is an .npz archive: expected one .npy array")
    try:
        return _as_memoryless(model, loaded, "--memoryless-policy")
    except PolicyError as exc:
        parser.error(str(exc))


def _memoryless_em(model: SurvivalModel, horizon: int, iterations: int, maxiter: int, quiet: bool,
                   method: str = "gradient-em", gtol: float | None = None):
    """The ``--memoryless-em`` search from the uniform policy: (policy, how it was found in
    words, the certificate dict or None)."""
    if method != "gradient-em":
        return _memoryless_log_p(model, horizon, iterations, method, gtol)
    from survival_em.pomdp.gradient_em import gradient_em

    result = gradient_em(model, horizon, iterations, policy_class="memoryless",
                         inner={"maxiter": maxiter}, progress=False if quiet else None)
    change = result.history[-1].max_policy_change if result.history else math.nan
    certified = "certified" if result.c5_certified else "not certified"
    method = (f"gradient EM, {iterations} iterations from uniform (a local optimum: a lower bound on "
              f"the best memoryless value); survival_em.pomdp.gradient_em.gradient_em over softmax "
              f"memoryless policies, inner L-BFGS-B maxiter {maxiter}, last max policy change {change:.3g}, "
              f"C5 chain {certified}")
    return result.policy, method, None


def _memoryless_log_p(model: SurvivalModel, horizon: int, iterations: int, method: str,
                      gtol: float | None):
    """:func:`~survival_em.pomdp.memoryless_opt.optimise_memoryless` from uniform."""
    from survival_em.pomdp.memoryless_opt import optimise_memoryless

    gtol = DEFAULT_GTOL if gtol is None else gtol
    res = optimise_memoryless(model, horizon, method, max_iter=iterations, gtol=gtol)
    status = (f"a KKT point of log P to gtol {gtol:g}" if res.converged
              else f"NOT a KKT point to gtol {gtol:g}: stopped by {res.message}")
    words = (f"{method} on log P(Ā_T) over stationary memoryless policies π(a|o) "
             f"(survival_em.pomdp.memoryless_opt.optimise_memoryless), {res.iterations} iterations "
             f"(at most {iterations}), {res.evaluations} evaluations from uniform: log P = "
             f"{res.log_survival!r}, KKT residual (Frank–Wolfe gap Σ_o max_a ∂log P/∂π(a|o) − ρ(o)) "
             f"= {res.kkt_residual:.3g}, {status}; monotone {res.monotone}. A local optimum at best: "
             "a lower bound on the best memoryless value, not the optimum")
    certificate = {"objective": "log_survival", "method": method, "value": res.log_survival,
                   "kkt_residual": res.kkt_residual, "kkt_residual_definition":
                   "sum over o of max_a dlogP/dpi(a|o) - sum_a pi(a|o) dlogP/dpi(a|o) (Frank-Wolfe gap; "
                   "0 exactly at a KKT point on the product of simplices)",
                   "max_logit_gradient": res.max_logit_grad, "gtol": gtol,
                   "converged": res.converged, "monotone": res.monotone,
                   "iterations": res.iterations, "max_iterations": iterations,
                   "evaluations": res.evaluations, "local_optimum_only": True}
    return res.policy, words, certificate


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit status (argparse exits 2 on bad usage)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    out: Path = args.out
    if args.memoryless_maxiter is not None and args.memoryless_em is None:
        parser.error("`--memoryless-maxiter` only applies with `--memoryless-em`")
    for flag, given in (("--memoryless-method", args.memoryless_method),
                        ("--memoryless-gtol", args.memoryless_gtol)):
        if given is not None and args.memoryless_em is None:
            parser.error(f"`{flag}` only applies with `--memoryless-em`")
    method = args.memoryless_method or DEFAULT_MEMORYLESS_METHOD
    if args.memoryless_em is not None and args.memoryless_maxiter is not None and method != "gradient-em":
        parser.error(f"`--memoryless-maxiter` only applies with `--memoryless-method gradient-em`, "
                     f"not {method!r}")
    if args.memoryless_em is not None and args.memoryless_gtol is not None and method == "gradient-em":
        parser.error("`--memoryless-gtol` does not apply to `--memoryless-method gradient-em`")
    if args.pomdp_method is not None and not args.pomdp:
        parser.error("`--pomdp-method` only applies with `--pomdp`")
    files = [("--out", out), ("--out", sidecar_path(out))]
    if args.pomdp:
        files.append(("--out", pomdp_graph_path(out)))
    preflight(parser, files=files)
    kind, opts = args.model
    model = load_checked(parser, kind, opts, args.max_memory,  # exits 2 on bad input
                         **model_file_options(args))
    check_run_memory(parser, model, args.horizon, args.max_memory,
                     f"`--horizon` {args.horizon} on {model!r}")
    memoryless = None
    if args.memoryless_policy is not None:
        memoryless = (_load_memoryless_policy(parser, model, args.memoryless_policy),
                      f"supplied: {args.memoryless_policy}", None)
    source = {"paper-grid": "paper-grid", "file": opts.get("path")}.get(kind)
    if kind == "random":
        source = "random:" + str(opts["seed"]) + ":" + ",".join(map(str, opts["sizes"]))
    if args.pomdp:
        blocks = model.n_actions * model.n_observations * (model.n_states + 1)
        if model.is_fully_observed or blocks > POMDP_MAX_BLOCK_ENTRIES:
            parser.error(f"`--pomdp` needs a POMDP whose planning form fits: {model!r} is "
                         + ("fully observed (its optima are vi_finite and survival_dp)"
                            if model.is_fully_observed else
                            f"{blocks:,} block entries, more than {POMDP_MAX_BLOCK_ENTRIES:,}"))
    stages = 2 + (args.memoryless_em is not None) + bool(args.pomdp)
    with progress(stages, desc="groundtruth", unit="stage", enabled=False if args.quiet else None) as bar:
        bar.set_postfix(stage="optima and baselines")
        truth = ground_truth(model, args.horizon, args.discount, progress=False)  # a stage
        bar.update()
        if args.memoryless_em is not None:
            bar.set_postfix(stage=f"best memoryless ({method})")
            maxiter = args.memoryless_maxiter or DEFAULT_MEMORYLESS_MAXITER
            memoryless = _memoryless_em(model, args.horizon, args.memoryless_em, maxiter, args.quiet,
                                        method, args.memoryless_gtol)
            bar.update()
        if memoryless is not None:
            truth = with_best_memoryless(truth, model, memoryless[0], found_by=memoryless[1],
                                         certificate=memoryless[2])
        optima = None
        if args.pomdp:
            bar.set_postfix(stage="POMDP optimum (policy graphs)")
            optima = _pomdp_optima(parser, model, args.horizon, args.pomdp_method or "auto")
            bar.update()
        bar.set_postfix(stage="writing")
        try:
            write_ground_truth(model, args.horizon, out, args.discount, source=source, truth=truth)
            if optima is not None:
                write_policy_graphs(model, args.horizon, optima, pomdp_graph_path(out), source=source)
        except OSError as exc:
            print(f"{parser.prog}: error: `--out` {str(out)!r}: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            return 2
        bar.update()
    if not args.quiet:
        print(_summary(read_ground_truth(out)["header"], out))
        if optima is not None:
            print(_pomdp_summary(read_policy_graphs(pomdp_graph_path(out))["header"],
                                 pomdp_graph_path(out)))
    return 0


if __name__ == "__main__":
    from survival_em.core.resources import huge_pages_off

    huge_pages_off()
    sys.exit(main())
