"""Memoryless ground truth on the paper grid: the optimisers of log P(Ā_T | π) by value per second.

Runs :func:`survival_em.pomdp.memoryless_opt.optimise_memoryless` with each ``--methods`` entry
from the uniform policy on ``paper_grid()`` (196,344 states, 38,880 observations) at
``--horizon`` T, each for at most ``--budget`` wall seconds (checked between iterations), and
first times one value-and-gradient sweep against observation EM's E-step (side by side), then
prints one row per method: log P reached, seconds, evaluations, the KKT residual (the
Frank–Wolfe gap Σ_o max_a g − ρ), the logit-gradient sup norm, converged (residual ≤ gtol)
and monotone, then the value each method had reached at fixed times (the value-per-second
comparison), and the fully observed optimum (survival_dp) for reference. The machine's load
average is printed before and after: on a shared machine timings are noisy, compare rows of
one run.

    python benchmarks/bench_memoryless.py --horizon 50 --budget 120 [--methods em,squarem]
           [--gtol 1e-6] [--out best.npy]

``--out`` saves the best policy found (an (O, A) .npy, loadable by
``python -m survival_em.rl.groundtruth --memoryless-policy``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from survival_em.mdp.planning import survival_dp
from survival_em.pomdp.memoryless_grad import memoryless_log_survival
from survival_em.pomdp.memoryless_opt import DEFAULT_GTOL, METHODS, optimise_memoryless
from survival_em.pomdp.observation_em import posterior_observation_counts
from survival_em.worlds.grid import paper_grid


def _value_at(history, seconds: float) -> float:
    best = -np.inf
    for rec in history:
        if rec.seconds <= seconds:
            best = max(best, rec.value)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--budget", type=float, default=60.0, help="wall seconds per method")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--gtol", type=float, default=DEFAULT_GTOL)
    parser.add_argument("--max-iter", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3, help="timings of one sweep vs one E-step")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    methods = args.methods.split(",")
    model = paper_grid()
    print(f"paper grid: S = {model.n_states}, O = {model.n_observations}, A = {model.n_actions}, "
          f"T = {args.horizon}, budget {args.budget:g} s per method, gtol {args.gtol:g}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    full = survival_dp(model.fully_observed(), args.horizon)
    full_value = float(full.log_survival)
    print(f"fully observed optimum (survival_dp): log P = {full_value:.6f} "
          f"({time.perf_counter() - t0:.1f} s)")
    uniform = np.full((model.n_observations, model.n_actions), 1.0 / model.n_actions)
    sweep, e_step = [], []
    for _ in range(args.repeats):  # interleaved, so that both see the same load
        t = time.perf_counter()
        memoryless_log_survival(model, uniform, args.horizon)
        sweep.append(time.perf_counter() - t)
        t = time.perf_counter()
        posterior_observation_counts(model, uniform, args.horizon)
        e_step.append(time.perf_counter() - t)
    print(f"one value + gradient (memoryless_log_survival): median {np.median(sweep):.2f} s; "
          f"observation EM's E-step (posterior_observation_counts): median {np.median(e_step):.2f} s "
          f"({args.repeats} runs each, interleaved; ratio {np.median(e_step) / np.median(sweep):.2f})")
    results = []
    for method in methods:
        res = optimise_memoryless(model, args.horizon, method, max_iter=args.max_iter,
                                  gtol=args.gtol, budget=args.budget)
        results.append(res)
        print(f"  {method}: {res.message}", flush=True)
    print(f"\n{'method':<9} {'log P':>12} {'seconds':>8} {'evals':>6} {'iters':>6} {'rejected':>8} "
          f"{'KKT gap':>10} {'|∇φ|∞':>10} {'converged':>9} {'monotone':>8}")
    for r in results:
        print(f"{r.method:<9} {r.log_survival:>12.6f} {r.seconds:>8.1f} {r.evaluations:>6} "
              f"{r.iterations:>6} {r.rejected:>8} {r.kkt_residual:>10.3g} {r.max_logit_grad:>10.3g} "
              f"{r.converged!s:>9} {r.monotone!s:>8}")
    marks = [t for t in (10, 30, 60, 120, 300, 600) if t <= args.budget]
    print("\nlog P reached by wall time (s): " + " ".join(f"{t:>10}" for t in marks))
    for r in results:
        print(f"{r.method:<31} " + " ".join(f"{_value_at(r.history, t):>10.5f}" for t in marks))
    print(f"\nfully observed optimum {full_value:.6f}; load average {os.getloadavg()[0]:.2f}")
    if args.out:
        best = max(results, key=lambda r: r.log_survival)
        np.save(args.out, np.asarray(best.probs))
        print(f"saved the {best.method} policy (log P {best.log_survival:.6f}) to {args.out}")


if __name__ == "__main__":
    main()
