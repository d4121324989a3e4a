"""``python -m survival_em.verify``: check the paper's claims numerically, print a table.

Exit status: 0 when every check passes, 1 when a claim fails, 2 on bad usage or bad input (a
model that cannot be read, an output path that cannot be written, a run that would not fit in
memory), never 1 for a bad path. Every output path and the memory estimate are checked before
any work starts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from survival_em import __version__
from survival_em.core.atomic import write_atomic_file
from survival_em.core.display import terminal_width
from survival_em.core.model import SurvivalModel
from survival_em.core.progress import progress
from survival_em.verify.checks import CheckResult, model_checks, random_model_checks, run_model
from survival_em.verify.report import format_table as _format_table
from survival_em.verify.report import print_explain, print_table, verdict, wrap
from survival_em.verify.rows import ROWS
from survival_em.verify.timing import Timings, format_timings
from survival_em.verify.worker import WorldsRows, default_jobs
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

DEFAULT_HORIZON = 50
DEFAULT_ITERATIONS = 3
DEFAULT_RANDOM_MODELS = 8
E_STEPS = {"soft-bellman": ("soft-bellman",), "posterior": ("posterior",),
           "both": ("soft-bellman", "posterior")}


#: Every row id, from the one registry of rows (:data:`survival_em.verify.rows.ROWS`).
KNOWN_IDS = frozenset(ROWS)


def _policy_class(text: str) -> str:
    if text in ("memoryless", "belief"):
        return text
    if text.startswith("fsc:"):
        try:
            if int(text[4:]) >= 1:
                return text
        except ValueError:
            pass
    raise argparse.ArgumentTypeError(
        f"`--policy-class` {text!r}: expected memoryless, fsc:N (N >= 1) or belief")


def _claim_ids(text: str) -> set[str]:
    ids = {x.strip().upper() for x in text.split(",") if x.strip()}
    unknown = sorted(ids - KNOWN_IDS)
    if not ids or unknown:
        raise argparse.ArgumentTypeError(
            f"`--claims` {text!r}: unknown ids {unknown}; known: {', '.join(sorted(KNOWN_IDS))}")
    return ids


def _explain_ids(text: str) -> str | set[str]:
    if text.strip().lower() == "all":
        return "all"
    try:
        return _claim_ids(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"`--explain` {text!r}: expected all or comma-separated ids; known: "
            f"{', '.join(sorted(KNOWN_IDS))}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m survival_em.verify",
        description="Check the claims of 'On Reward Function for Survival' numerically.",
    )
    parser.add_argument("--model", type=model_spec_arg, default=("paper-grid", {}),
                        help="paper-grid (default), random:SEED[:S,A[,O]], or a model file "
                             "(.npz, .POMDP, PRISM, JANI, DRN)")
    parser.add_argument("--horizon", type=int_arg("--horizon"), default=DEFAULT_HORIZON,
                        help=f"horizon T (default {DEFAULT_HORIZON})")
    parser.add_argument("--random-models", type=int_arg("--random-models"),
                        default=DEFAULT_RANDOM_MODELS,
                        help="seeded tiny models checked against brute force "
                             f"(default {DEFAULT_RANDOM_MODELS})")
    parser.add_argument("--iterations", type=int_arg("--iterations"),
                        default=DEFAULT_ITERATIONS,
                        help=f"EM iterations on the model (default {DEFAULT_ITERATIONS})")
    parser.add_argument("--e-step", choices=sorted(E_STEPS), default="both",
                        help="which EM variants run on the model (default both)")
    parser.add_argument("--policy-class", type=_policy_class, default="memoryless",
                        help="POMDP rows Q1-Q8: memoryless (default), fsc:N or belief")
    parser.add_argument("--claims", type=_claim_ids, metavar="IDS",
                        help="comma-separated ids to check, e.g. C1,C4,P3 (default all)")
    parser.add_argument("--self-check", action="store_true",
                        help="also run the library's self-checks on tiny seeded models (R1-R7, "
                             "S1, C3, C6, C12; default: only in the paper-grid run)")
    parser.add_argument("--worlds", action="store_true",
                        help="also run the rows about the built-in worlds (tiger, aliased rooms, "
                             "small grid: Q1-Q8; default: only in the paper-grid run)")
    parser.add_argument("--plot", type=Path, metavar="DIR",
                        help="write PNG figures (needs matplotlib)")
    parser.add_argument("--json", type=Path, metavar="PATH",
                        help="write a machine-readable report (atomically)")
    parser.add_argument("--max-memory", type=max_memory_arg, metavar="SIZE", help=MAX_MEMORY_HELP)
    parser.add_argument("--jobs", type=int_arg("--jobs"), default=default_jobs(), metavar="N",
                        help="processes: with N >= 2 the built-in worlds' rows (Q1-Q8) run in a "
                             "worker process beside the model's stages (default: 2 on two or "
                             "more cores, else 1)")
    parser.add_argument("--explain", type=_explain_ids, metavar="ID",
                        help="after the run, print the full record of row ID (or IDS, comma-"
                             "separated, or all): its whole statement, what it is about, what it "
                             "compares (method) and its detail values; printed with --quiet too")
    parser.add_argument("--quiet", action="store_true",
                        help="print only the verdict line (and what --explain asks for)")
    parser.add_argument("--timings", action="store_true",
                        help="also print the wall and CPU seconds of each stage and the rows it "
                             "produced (the --json report always has them)")
    parser.add_argument("--version", action="version", version=f"survival-em {__version__}")
    add_model_file_arguments(parser)
    return parser


def grid_checks(model: SurvivalModel, run) -> list[CheckResult]:
    """The spec's facts about the default paper grid."""
    from survival_em.verify.checks import _check

    out = []
    if model.metadata.get("name") == "paper-grid" and model.n_states == 196_344:
        n_start = int((model.initial > 0).sum())
        out.append(_check("F1", "grid: 196,344 states, 38,880 observations, 648 starts",
                          abs(model.n_states - 196_344) + abs(model.n_observations - 38_880)
                          + abs(n_start - 648), 0))
        # S(1) = Σ_s P(s₀=s) f(60) = 1 in exact arithmetic; log S(1) is a logsumexp
        # over 3,240 equal terms, exact to a few ulp.
        out.append(_check("F2", "grid: S(1) = 1 (f(60) = 1; to rounding)",
                          abs(run.uniform.survival_curve[1] - 1.0), 1e-14))
        median = run.uniform.median_lifetime
        out.append(_check("F3", f"grid: uniform π median lifetime = 13 (got {median})",
                          math.inf if median is None else abs(median - 13), 0,
                          {"median_lifetime": median,
                           "survival_at_26": float(run.uniform.survival_curve[26])
                           if run.horizon >= 26 else None}))
    return out


def storm_checks(seeds, horizon: int = 5) -> list[CheckResult]:
    """survival_dp against Storm's Pmin=? [F<=T "dead"], when stormpy is installed."""
    try:
        from survival_em.verify.storm import storm_max_survival
    except ImportError:  # pragma: no cover - storm.py itself imports stormpy lazily
        return []
    import numpy as np

    from survival_em.mdp.planning import survival_dp
    from survival_em.worlds.random_models import random_model

    worst = 0.0
    try:
        for seed in seeds:
            model = random_model(seed, 5, 3, survival_per_action=seed % 2 == 1)
            storm = storm_max_survival(model, horizon)
            ours = survival_dp(model, horizon)
            worst = max(worst, abs(math.exp(ours.log_survival) - math.exp(storm.log_survival)),
                        float(np.max(np.abs(np.exp(ours.state_log_survival)
                                            - storm.state_survival))))
    except ImportError:
        return [CheckResult("S1", "survival DP = Storm (stormpy not installed)", math.nan, 1e-12,
                            True, False, {"skipped": "stormpy is not installed"}, TINY)]
    from survival_em.verify.checks import _check

    return [_check("S1", "survival DP = 1 − Storm Pmin[F≤T dead]", worst, 1e-12)]


def _verdict(r: CheckResult) -> str:
    return verdict(r)


def format_table(results: list[CheckResult], width: int | None = None) -> str:
    """The verify table as plain text (:func:`survival_em.verify.report.format_table`)."""
    return _format_table(results, width)


def _write_json_atomic(path: Path, payload: dict) -> None:
    write_atomic_file(path, lambda fh: json.dump(payload, fh, indent=2, allow_nan=True), mode="w")


#: Rows about the library's tiny seeded models only (run with --self-check).
SELF_CHECK_IDS = {"R1", "R2", "R3", "R4", "R5", "R6", "R7", "S1", "C3", "C6", "C12", "D1", "G1"}
#: Rows about the built-in worlds (tiger, aliased rooms, small grid; run with --worlds).
WORLD_IDS = {f"Q{i}" for i in range(1, 9)}
TINY = "tiny random models"
WORLDS = "built-in worlds"
#: Claims that read the model under study and, with --self-check, the tiny models too.
_MIXED = {"C1", "C2", "C4", "C5", "C7", "C10"}


def _scope(args) -> tuple[bool, bool]:
    """(self-checks, built-in worlds): both in the default paper-grid run; for another
    ``--model`` only when asked (--self-check, --worlds, or their ids in --claims)."""
    full = args.model[0] == "paper-grid"
    only = args.claims or set()
    return (full or args.self_check or bool(only & SELF_CHECK_IDS),
            full or args.worlds or bool(only & WORLD_IDS))


def model_name(model: SurvivalModel) -> str:
    """The name the table uses for the model under study."""
    return str(model.metadata.get("name") or "the model")


def _about(row: CheckResult, name: str, self_check: bool) -> CheckResult:
    if row.about:
        return row
    rid = row.id
    if rid in SELF_CHECK_IDS:
        about = TINY
    elif rid in WORLD_IDS:
        about = WORLDS
    elif rid in ("C9", "C11", "C13"):
        about = f"{name} + built-in example" + (f" + {TINY}" if rid == "C9" and self_check else "")
    elif rid in _MIXED and self_check:
        about = f"{name} + {TINY}"
    else:
        about = name
    return row._replace(about=about)


def _run(args, model, say=None, timings=None) -> tuple[list[CheckResult], object]:
    say = say or progress(enabled=False)
    timings = Timings() if timings is None else timings
    only = args.claims
    self_check, worlds = _scope(args)
    worlds = worlds and (only is None or bool(only & WORLD_IDS))
    # the Q rows read only the built-in worlds: started first, beside the model's stages
    world_rows = WorldsRows(args.policy_class, args.jobs) if worlds else None
    try:
        return _run_stages(args, model, say, timings, self_check, world_rows)
    finally:
        if world_rows is not None:
            world_rows.close()


def _run_stages(args, model, say, timings, self_check, world_rows):
    from survival_em.verify.claims import CLAIMS, check_claims, main_run, tiny_runs
    from survival_em.verify.experiment import experiment_rows, experiment_run, is_paper_grid
    from survival_em.verify.rows import label

    only = args.claims
    say.set_description("verify: planning on the model (VI, survival DP, uniform π)")
    # The MDP rows plan on the state: on a POMDP, on purpose, through its fully observed view
    # (on the paper grid every reachable belief is a point mass, so nothing is lost: Q6).
    run = timings.shared("planning on the model: VI, survival DP, 3 evaluations", run_model,
                         model.fully_observed(), args.horizon)
    results = (timings.run("grid facts", grid_checks, model, run)
               + timings.run("model checks", model_checks, run))
    if self_check:
        say.set_description("verify: self-checks on tiny models")
        results += timings.run("brute force on tiny models", random_model_checks,
                               range(args.random_models))
        results += timings.run("Storm on tiny models", storm_checks, range(min(3, args.random_models)))
    say.set_description("verify: EM on the model")
    main = main_run(run, args.iterations, E_STEPS[args.e_step], progress=False if args.quiet else None,
                    timings=timings)
    say.set_description("verify: the claims")
    tiny = timings.shared("EM on tiny models", tiny_runs, range(args.random_models)) if self_check else []
    claim_ids = set(CLAIMS) if only is None else only
    if not self_check:
        claim_ids = claim_ids - SELF_CHECK_IDS
    results += check_claims(main, tiny, claim_ids, timings)
    if not model.is_fully_observed and not is_paper_grid(model) and (
            only is None or bool(only & {"Q2", "Q3", "Q5", "Q9", "Q10", "Q11"})):
        # a POMDP file: its own POMDP rows (the MDP rows above are its hidden-state MDP's)
        from survival_em.verify.pomdp_checks import model_pomdp_checks

        say.set_description("verify: POMDP rows on the model (optima, policy graphs, EM)")
        results += model_pomdp_checks(model, args.horizon, about=model_name(model),
                                      timings=timings, policy_class=args.policy_class)
    if world_rows is not None:
        say.set_description("verify: built-in worlds (POMDP rows)")
        results += world_rows.take(timings)
    if is_paper_grid(model) and (only is None or any(i.startswith("X") for i in only)):
        # X1–X5: the paper's experiment, a short seeded Sarsa(λ) run scored exactly.
        say.set_description("verify: the paper's experiment (X rows)")
        from survival_em.verify.experiment import X_HORIZON, dp_tail

        dp = dp_tail(model, run.dp.policy, X_HORIZON) if run.horizon >= X_HORIZON else None
        ex = timings.shared("experiment: Sarsa(λ) training, exact scoring", experiment_run, model,
                            dp_policy=dp)
        results += timings.run("experiment rows", experiment_rows, ex)
    if only is not None:
        results = [r for r in results if r.id in only]
    name = model_name(model)
    if not model.is_fully_observed and not is_paper_grid(model):
        name += " (hidden state)"  # the MDP rows: planned on the state the agent does not see
    return [label(_about(r, name, self_check)) for r in results], main


def _plots(directory: Path, main) -> list[str]:
    from survival_em.mdp.inference import evaluate
    from survival_em.verify.plots import plot_em_history, plot_survival_curves

    base = main.base
    histories = {name: res.history for name, res in
                 (("soft-bellman", main.soft), ("posterior", main.posterior)) if res is not None}
    curves = {"uniform": base.uniform.survival_curve, "value iteration": base.vi_eval.survival_curve,
              "survival DP": base.dp_eval.survival_curve}
    for name, res in (("soft-bellman EM", main.soft), ("posterior EM", main.posterior)):
        if res is not None:
            curves[name] = evaluate(base.model, res.policy, base.horizon).survival_curve
    return [str(plot_em_history(histories, base.vi.value, base.dp.log_survival,
                                directory / "em_history.png")),
            str(plot_survival_curves(curves, directory / "survival_curves.png"))]


def _history_json(main) -> dict:
    return {name: [r._asdict() for r in res.history] for name, res in
            (("soft-bellman", main.soft), ("posterior", main.posterior)) if res is not None}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    kind, opts = args.model
    start = time.perf_counter()
    preflight(parser, files=[("--json", args.json)], folders=[("--plot", args.plot)], mkdir=True)
    if args.plot is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            parser.error("`--plot` needs matplotlib: pip install 'survival-em[plot]'")
    say = progress(None, "verify: building the model", "", False if args.quiet else None)
    timings = Timings()
    try:
        model = timings.shared("build the model", load_checked, parser, kind, opts, args.max_memory,
                            **model_file_options(args))
        check_run_memory(parser, model, args.horizon, args.max_memory,
                         f"`--horizon` {args.horizon} on {model!r}")
    except SystemExit:
        say.close()
        raise
    output_errors = []
    figures = []
    try:
        try:
            results, main_run_ = _run(args, model, say, timings)
        except MemoryError:
            parser.error("the run ran out of memory (the estimate was too low: lower `--horizon`)")
        if args.plot is not None:
            say.set_description("verify: figures")
            try:
                figures = timings.run("figures", _plots, args.plot, main_run_)
            except (OSError, RuntimeError, ValueError) as exc:
                output_errors.append(f"`--plot` {str(args.plot)!r}: {type(exc).__name__}: {exc}")
    finally:
        say.close()
    elapsed = time.perf_counter() - start
    failed = [r for r in results if not r.passed]
    if not args.quiet:
        _print_summary(args, model, main_run_, results, figures)
    if args.timings and not args.quiet:
        print(format_timings(timings, elapsed))
        print()
    if args.explain is not None:
        print_explain(results, args.explain, missing_hint=_missing_hint)
        print()
    skipped = sum(_verdict(r) == "skipped" for r in results)
    print(f"{len(results) - len(failed) - skipped} passed, {len(failed)} failed, {skipped} skipped "
          f"({sum(r.finding for r in results)} findings) in {elapsed:.1f} s")
    if args.json is not None:
        try:
            _write_json_atomic(args.json, {
                "version": __version__,
                "model": {"repr": repr(model), "n_states": model.n_states,
                          "n_actions": model.n_actions, "n_observations": model.n_observations,
                          "metadata": model.metadata},
                "horizon": args.horizon,
                "iterations": args.iterations,
                "checks": [r._asdict() for r in results],
                "em_history": _history_json(main_run_),
                "figures": figures,
                "output_errors": output_errors,
                "elapsed_s": elapsed,
                "timings": timings.as_json(),
            })
        except OSError as exc:
            output_errors.append(f"`--json` {str(args.json)!r}: {type(exc).__name__}: {exc}")
    for line in output_errors:
        print(f"{parser.prog}: error: {line}", file=sys.stderr)
    if failed:
        return 1
    return 2 if output_errors else 0


def _missing_hint(rid: str) -> str:
    """Why a row that --explain asks for may be missing from the run."""
    if rid in SELF_CHECK_IDS:
        return " (--self-check adds the tiny-model self-checks)"
    if rid in WORLD_IDS:
        return " (--worlds adds the built-in worlds' rows)"
    return " (not computed for this model, or left out by --claims)"


def _print_summary(args, model, main_run_, results, figures) -> None:
    """The run's headline numbers, then the table, each line wrapped to the terminal's width."""
    width = terminal_width(sys.stdout)
    base = main_run_.base
    lines = [f"survival-em {__version__}: {model!r}, T = {args.horizon}, "
             f"EM iterations = {args.iterations}",
             f"uniform π: log P(Ā_T) = {base.uniform.log_survival:.6g}, "
             f"T·J_T = {base.uniform.expected_log_reward:.6g}, "
             f"median lifetime = {base.uniform.median_lifetime}",
             f"value iteration: max T·J_T = {base.vi.value:.10g}, "
             f"its log P(Ā_T) = {base.vi_eval.log_survival:.10g}",
             f"survival DP: max log P(Ā_T) = {base.dp.log_survival:.10g}"]
    for name, res in (("soft-bellman EM", main_run_.soft), ("posterior EM", main_run_.posterior)):
        if res is not None:
            last = res.history[-1]
            lines.append(f"{name}: −F = {last.neg_free_energy:.10g}, T·J_T = "
                         f"{last.expected_log_reward:.10g}, log P(Ā_T) = {last.log_survival:.10g}")
    self_check, worlds = _scope(args)
    if not (self_check and worlds):
        adds = ([] if self_check else ["--self-check adds tiny-model self-checks"]) + (
            [] if worlds else ["--worlds the built-in worlds" if not self_check
                               else "--worlds adds the built-in worlds"])
        lines.append(f"rows about the model only; {', '.join(adds)}")
    lines.append("--explain ID prints a row's full record (statement, method, detail values)")
    for line in lines:
        print(wrap(line, width))
    print()
    print_table(results, sys.stdout, width)
    for path in figures:
        print(f"figure: {path}")
    print()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
