"""``python -m survival_em.sweep {claims,grid,sarsa}``: a sweep on Dask from the command line.

Bad arguments exit 2 with the message; an interrupt (Ctrl-C) keeps what finished, writes the
outputs and exits 130 (rerun the same command with ``--resume``).
"""

from __future__ import annotations

import argparse
import sys

from survival_em.sweep.claims import SUPPORTED_CLAIMS
from survival_em.sweep.engine import run_sweep
from survival_em.sweep.tasks import claims_sweep, grid_sweep, parse_param, sarsa_sweep

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m survival_em.sweep",
                                description="Sweeps over models, grid parameters or seeds, on Dask.")
    sub = p.add_subparsers(dest="kind", required=True)
    common = argparse.ArgumentParser(add_help=False)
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        spec = _spec(args)
        result = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                           resume=args.resume, batch=args.batch, progress=args.progress, plot=args.plot)
    except KeyboardInterrupt:
        print(f"interrupted: what finished is in {args.out}; rerun with --resume", file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _report(result)
    return 0
