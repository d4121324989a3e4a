"""``python -m survival_em.verify``: check the paper's claims numerically, print a table.

Exit status: 0 when every check passes, 1 when one fails, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from . import __version__
from .checks import CheckResult, model_checks, random_model_checks, run_model
from .errors import ModelError
from .model import SurvivalModel

DEFAULT_HORIZON = 100
DEFAULT_RANDOM_MODELS = 8


def _parse_model(spec: str) -> tuple[str, dict]:
    """``paper-grid`` | ``random:SEED[:S,A[,O]]`` | a path to a saved ``.npz``."""
    if spec == "paper-grid":
        return "paper-grid", {}
    if spec.startswith("random:"):
        parts = spec.split(":")
        try:
            seed = int(parts[1])
            sizes = [int(x) for x in parts[2].split(",")] if len(parts) > 2 else [5, 3]
        except (ValueError, IndexError):
            raise argparse.ArgumentTypeError(
                f"`--model` {spec!r}: expected random:SEED or random:SEED:S,A[,O]") from None
        if len(sizes) not in (2, 3) or min(sizes) < 1 or len(parts) > 3:
            raise argparse.ArgumentTypeError(
                f"`--model` {spec!r}: sizes must be S,A or S,A,O, each >= 1")
        return "random", {"seed": seed, "sizes": sizes}
    if not Path(spec).is_file():
        raise argparse.ArgumentTypeError(
            f"`--model` {spec!r}: not 'paper-grid', 'random:SEED' or an existing .npz file")
    return "file", {"path": spec}


def _positive(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"`{name}` {text!r}: expected an integer") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"`{name}` {value}: expected >= 1")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m survival_em.verify",
        description="Check the claims of 'On Reward Function for Survival' numerically.",
    )
    parser.add_argument("--model", type=_parse_model, default=("paper-grid", {}),
                        help="paper-grid (default), random:SEED[:S,A[,O]], or a saved .npz")
    parser.add_argument("--horizon", type=_positive("--horizon"), default=DEFAULT_HORIZON,
                        help=f"horizon T (default {DEFAULT_HORIZON})")
    parser.add_argument("--random-models", type=_positive("--random-models"),
                        default=DEFAULT_RANDOM_MODELS,
                        help="seeded tiny models checked against brute force "
                             f"(default {DEFAULT_RANDOM_MODELS})")
    parser.add_argument("--json", type=Path, metavar="PATH",
                        help="write a machine-readable report (atomically)")
    parser.add_argument("--quiet", action="store_true", help="print only the verdict line")
    parser.add_argument("--version", action="version", version=f"survival-em {__version__}")
    return parser


def _load(kind: str, opts: dict) -> SurvivalModel:
    if kind == "paper-grid":
        from .grid import paper_grid

        return paper_grid()
    if kind == "random":
        from .random_models import random_model

        sizes = opts["sizes"]
        return random_model(opts["seed"], sizes[0], sizes[1],
                            sizes[2] if len(sizes) == 3 else None)
    from .io import load_model

    return load_model(opts["path"])


def grid_checks(model: SurvivalModel, run) -> list[CheckResult]:
    """The spec's facts about the default paper grid."""
    from .checks import _check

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
        from .storm import storm_max_survival
    except ImportError:  # pragma: no cover - storm.py itself imports stormpy lazily
        return []
    import numpy as np

    from .planning import survival_dp
    from .random_models import random_model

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
        return [CheckResult("S1", "survival DP = Storm (stormpy not installed: skipped)",
                            0.0, 1e-12, True, True)]
    from .checks import _check

    return [_check("S1", "survival DP = 1 − Storm Pmin[F≤T dead]", worst, 1e-12)]


def format_table(results: list[CheckResult]) -> str:
    width = max(len(r.statement) for r in results)
    lines = [f"{'id':<4} {'check':<{width}} {'residual':>10} {'tol':>8}  verdict",
             "-" * (width + 36)]
    for r in results:
        verdict = "finding" if r.finding else ("pass" if r.passed else "FAIL")
        tol = "-" if math.isinf(r.tolerance) else f"{r.tolerance:.0e}"
        lines.append(f"{r.id:<4} {r.statement:<{width}} {r.residual:>10.2e} {tol:>8}  {verdict}")
    return "\n".join(lines)


def _write_json_atomic(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(payload, fh, indent=2, allow_nan=True)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    kind, opts = args.model
    start = time.perf_counter()
    try:
        model = _load(kind, opts)
    except ModelError as exc:
        parser.error(str(exc))  # exits 2
    run = run_model(model, args.horizon)
    seeds = range(args.random_models)
    results = (grid_checks(model, run) + model_checks(run) + random_model_checks(seeds)
               + storm_checks(range(min(3, args.random_models))))
    elapsed = time.perf_counter() - start
    failed = [r for r in results if not r.passed]
    if not args.quiet:
        print(f"survival-em {__version__}: {model!r}, T = {args.horizon}")
        print(f"uniform π: log P(Ā_T) = {run.uniform.log_survival:.6g}, "
              f"T·J_T = {run.uniform.expected_log_reward:.6g}, "
              f"median lifetime = {run.uniform.median_lifetime}")
        print(f"value iteration: max T·J_T = {run.vi.value:.10g}, "
              f"its log P(Ā_T) = {run.vi_eval.log_survival:.10g}")
        print(f"survival DP: max log P(Ā_T) = {run.dp.log_survival:.10g}\n")
        print(format_table(results))
        print()
    print(f"{len(results) - len(failed)} passed, {len(failed)} failed "
          f"({sum(r.finding for r in results)} findings) in {elapsed:.1f} s")
    if args.json is not None:
        _write_json_atomic(args.json, {
            "version": __version__,
            "model": {"repr": repr(model), "n_states": model.n_states,
                      "n_actions": model.n_actions, "n_observations": model.n_observations,
                      "metadata": model.metadata},
            "horizon": args.horizon,
            "checks": [r._asdict() for r in results],
            "elapsed_s": elapsed,
        })
    return 1 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
