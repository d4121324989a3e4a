"""``python -m survival_em.sweep {claims,grid,sarsa}``: a sweep on Dask from the command line.

A bad argument exits 2 with one line on stderr, before anything is created or connected to: each
option, the tasks (counted, never listed), the ``--out`` folder, the memory of the results, then
the scheduler; the folder is made only once the cluster is reached. ``--plan`` prints what would
run and exits. An interrupt (Ctrl-C) keeps what finished, writes the outputs and exits 130 (rerun
the same command with ``--resume``); a write that fails mid-sweep exits 1 with one line.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from survival_em.core.resources import format_bytes
from survival_em.sweep.claims import SUPPORTED_CLAIMS
from survival_em.sweep.engine import SweepWarning, plan_sweep, run_sweep
from survival_em.sweep.tasks import claims_sweep, grid_sweep, parse_param, sarsa_sweep
from survival_em.worlds.cli_args import max_memory_arg

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (``PROG: error: MESSAGE``), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m survival_em.sweep",
                description="Sweeps over models, grid parameters or seeds, on Dask.")
    sub = p.add_subparsers(dest="kind", required=True)
    common = _Parser(add_help=False)
    common.add_argument("--out", required=True, help="output directory (results.csv, summary.json, ...)")
    common.add_argument("--scheduler", default=None,
                        help="a running Dask scheduler, tcp://HOST:PORT (default: $DASK_SCHEDULER_ADDRESS, "
                             "else a LocalCluster)")
    common.add_argument("--workers", type=int, default=None,
                        help="LocalCluster worker processes (default: one per core)")
    common.add_argument("--resume", action="store_true",
                        help="finish the sweep in --out, skipping what is done")
    common.add_argument("--batch", type=int, default=None, help="tasks per Dask task")
    common.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                        help="progress bar (default: when stderr is a terminal)")
    common.add_argument("--plot", action=argparse.BooleanOptionalAction, default=True,
                        help="write figure.png")
    common.add_argument("--max-memory", type=max_memory_arg, default=None, metavar="SIZE",
                        help="refuse (exit 2) a sweep whose results would take more than SIZE in this "
                             "process, e.g. 8G (default: the memory available); 'unlimited' insists")
    common.add_argument("--plan", action="store_true",
                        help="check everything, print the tasks and what --out holds, and exit: "
                             "nothing is created or connected to")
    c = sub.add_parser("claims", parents=[common], help="claims over seeded random models")
    c.add_argument("--models", required=True, help="random:A-B:S,A[,O]")
    c.add_argument("--horizon", type=int, required=True)
    c.add_argument("--iterations", type=int, default=6)
    c.add_argument("--claims", default="C9,C11", help=f"comma-separated, of {','.join(SUPPORTED_CLAIMS)}")
    g = sub.add_parser("grid", parents=[common], help="paper_grid parameter sweeps")
    g.add_argument("--param", action="append", default=[], help="KEYWORD=V1,V2,... (repeatable)")
    g.add_argument("--horizon", type=int, required=True)
    g.add_argument("--max-count", type=int, default=20, help="cap of grid_lifetime_stats' counters")
    s = sub.add_parser("sarsa", parents=[common], help="the paper's Sarsa experiment over seeds")
    s.add_argument("--seeds", required=True, help="A-B")
    s.add_argument("--episodes", type=int, required=True)
    s.add_argument("--eval-every", type=int, default=None)
    s.add_argument("--eval-episodes", type=int, default=1000)
    s.add_argument("--exact-horizon", type=int, default=200)
    s.add_argument("--param", action="append", default=[], help="paper_grid KEYWORD=VALUE (repeatable)")
    return p


def _spec(args):
    if args.kind == "claims":
        return claims_sweep(args.models, args.horizon, args.iterations, args.claims)
    params = [parse_param(t) for t in args.param]
    if args.kind == "grid":
        return grid_sweep(params, args.horizon, args.max_count)
    return sarsa_sweep(args.seeds, args.episodes, eval_every=args.eval_every,
                       eval_episodes=args.eval_episodes, exact_horizon=args.exact_horizon, params=params)


def _report(result) -> None:
    print(f"{result.computed} tasks computed, {result.skipped} found done, of {result.total}, "
          f"in {result.seconds:.1f} s on {result.workers} worker(s)"
          + (f": {result.computed / result.seconds:.1f} tasks/s" if result.seconds > 0 else ""))
    for group, g in result.summary["groups"].items():
        freq = ", ".join(f"{v} {f['k']}/{f['n']} = {f['p']:.4g} [{f['ci95'][0]:.3g}, {f['ci95'][1]:.3g}]"
                         for v, f in g["frequency"].items())
        print(f"{group}: {freq}")
        for col, vs in g["values"].items():
            if vs.get("n"):
                q = vs["quantiles"]
                print(f"  {col}: median {q['0.5']:.4g} (95% CI {vs['quantile_ci95']['0.5'][0]:.4g}.."
                      f"{vs['quantile_ci95']['0.5'][1]:.4g}), 99% {q['0.99']:.4g}, max {q['1']:.4g}, "
                      f"{vs['positive']}/{vs['n']} > 0")
    if "task_memory_bytes" in result.summary:
        print(f"memory allowed per task: {result.summary['task_memory_bytes'] / 2**30:.2f} GiB "
              "(checked against each worker's memory_limit before the sweep)")
    print(f"outputs in {result.out_dir}")


def _print_plan(spec, plan, batch) -> None:
    where = (f"the cluster at {plan.scheduler[0]}" if plan.scheduler
             else f"a LocalCluster of {plan.workers or 'one worker per core'}"
                  + (" worker(s)" if plan.workers else ""))
    state = (f"resumes the sweep in {plan.out_dir} ({len(plan.done):,} tasks done)" if plan.resume
             else f"starts a new sweep in {plan.out_dir}")
    print(f"{spec.kind}: {plan.total:,} tasks, {plan.total - len(plan.done):,} to run on {where}, "
          f"{f'{batch} per batch' if batch else 'default batches'}; {state}; results about "
          f"{format_bytes(plan.memory)} in this process")


def _fail(parser, args, exc: BaseException, status: int) -> int:
    print(f"{parser.prog} {args.kind}: error: {' '.join(str(exc).split())}", file=sys.stderr)
    return status


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv=None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("always", SweepWarning)
        warnings.showwarning = _one_line_warning
        try:
            spec = _spec(args)
            options = dict(scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                           batch=args.batch, max_memory=args.max_memory)
            if args.plan:
                _print_plan(spec, plan_sweep(spec, args.out, **options), args.batch)
                return 0
            result = run_sweep(spec, args.out, progress=args.progress, plot=args.plot, **options)
        except KeyboardInterrupt:
            print(f"interrupted: what finished is in {args.out}; rerun with --resume", file=sys.stderr)
            return 130
        except ValueError as exc:  # SweepError and the other argument errors
            return _fail(parser, args, exc, 2)
        except OSError as exc:
            return _fail(parser, args, exc, 1)
    _report(result)
    return 0
