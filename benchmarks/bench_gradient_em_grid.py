"""Gradient EM (Algorithm 1, POMDP case) on the full paper grid, memoryless class, against the MDP optimum.

The paper's agent sees o = (x, a, b, c, Ê) (38,880 observations; the battery classes Ê hide
E) and acts memorylessly. This script runs ``gradient_em(model, T, K, policy_class="memoryless")``
from the uniform policy (θ⁰ = 0) with the inner L-BFGS-B ascent capped at ``--maxiter``
iterations per E-step, and prints after each EM iteration: the wall time, the inner iterations
and evaluations, −F(φ^k, θ^k), T·J_T(θ^{k+1}) = −F after the M-step (C4), log P(Ā_T | θ^{k+1}),
whether the ascent ended below its start (C5 certified otherwise), and, beside them, the
fully observed optima (value_iteration for T·J_T, survival_dp for log P) — the gap the
memoryless class leaves (its level is a lower bound on the best memoryless policy: EM
finds a local optimum).

    python benchmarks/bench_gradient_em_grid.py --horizon 50 --iterations 6 --maxiter 100 [--out F.npz]

``--out`` saves the final logits θ^K and the history (numpy .npz); ``--initial F.npz``
continues from such a file's logits.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.gradient_em import gradient_em
from survival_em.worlds.grid import paper_grid


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--maxiter", type=int, default=100, help="L-BFGS-B iterations per E-step")
    parser.add_argument("--out", default=None)
    parser.add_argument("--initial", default=None,
                        help="continue from the logits of an earlier --out file (its k restarts at 0)")
    args = parser.parse_args()
    horizon = args.horizon

    model = paper_grid()
    t0 = time.perf_counter()
    vi = value_iteration(model.fully_observed(), horizon).value
    dp = survival_dp(model.fully_observed(), horizon).log_survival
    print(f"paper grid, T = {horizon}: MDP optima T·J_T = {vi:.6f} (value_iteration), "
          f"log P = {dp:.6f} (survival_dp), {time.perf_counter() - t0:.1f} s\n")

    rows = []
    theta = np.zeros((model.n_observations, model.n_actions))
    if args.initial:
        theta = np.load(args.initial)["logits"]
    header = (f"{'k':>3} {'wall s':>8} {'inner it':>8} {'evals':>6} {'−F(φ^k,θ^k)':>13} {'T·J_T(θ^k+1)':>13} "
              f"{'log P':>11} {'gap T·J_T':>10} {'gap log P':>10} {'below start':>11}")
    print(header)
    print("-" * len(header))
    for k in range(args.iterations):
        t0 = time.perf_counter()
        res = gradient_em(model, horizon, 1, initial=theta, inner={"maxiter": args.maxiter},
                          progress=False)
        wall = time.perf_counter() - t0
        rec, inner = res.history[0], res.inner[0]
        theta = np.array(res.parameters)
        rows.append((k, wall, inner.iterations, inner.evaluations, rec.e_step_value,
                     rec.expected_log_reward, rec.log_survival, inner.ended_below_start))
        gap_j, gap_s = vi - rec.expected_log_reward, dp - rec.log_survival
        print(f"{k:>3} {wall:>8.1f} {inner.iterations:>8} {inner.evaluations:>6} {rec.e_step_value:>13.6f} "
              f"{rec.expected_log_reward:>13.6f} {rec.log_survival:>11.6f} {gap_j:>10.4f} "
              f"{gap_s:>10.4f} {str(inner.ended_below_start):>11}", flush=True)
    print("\nEach row is one EM iteration (E-step: L-BFGS-B from φ = θ^k; M-step θ^{k+1} = φ^k); "
          "T·J_T and log P are exact values of θ^{k+1}.")
    if args.out:
        np.savez(args.out, logits=theta, history=np.array([r[:7] for r in rows]), horizon=horizon,
                 mdp_expected_log_reward=vi, mdp_log_survival=dp)


if __name__ == "__main__":
    main()
