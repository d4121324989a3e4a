"""Per-step time of the finite-horizon backward pass on the paper grid vs a bandwidth bound.

    python benchmarks/bench_backward.py [--repeats 30]

The bound: one backward step must read the sparse transition matrix once
(data + column indices + row pointers). Its time at the machine's read
bandwidth, measured here with numpy reductions over a 512 MiB array on one and
on all cores, is the floor no implementation can beat. Rows:

* scipy CSR mat-vec, one call (one core): the plain baseline.
* hard step: Vₜ = max_a [r + P Vₜ₊₁] with its argmax (value iteration).
* logsumexp step: Vₜ = log Σ_a π(a|s) exp(r + P Vₜ₊₁) (the soft-Bellman E-step's value).
* soft E-step step: the logsumexp step plus writing π_Q,t = π exp(Ψ − V).
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from survival_em import uniform_policy
from survival_em.core import backups as bk
from survival_em.mdp.em import soft_bellman_e_step
from survival_em.worlds.grid import paper_grid


def best_and_median(fn, repeats: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times))


def read_bandwidth(n_threads: int, repeats: int, nbytes: int = 512 << 20) -> float:
    """Bytes/s of numpy sums over ``nbytes`` split across ``n_threads`` threads."""
    data = np.ones(nbytes // 8)
    parts = np.array_split(data, n_threads)
    pool = ThreadPoolExecutor(n_threads)

    def run():
        list(pool.map(np.sum, parts))

    best, _ = best_and_median(run, repeats)
    pool.shutdown()
    return nbytes / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    model = paper_grid().fully_observed()  # the MDP planners: its beliefs are point masses
    tm = model.transition_matrix
    matrix_bytes = tm.data.nbytes + tm.indices.nbytes + tm.indptr.nbytes
    bw1 = read_bandwidth(1, 10)
    bwn = read_bandwidth(cores, 10)
    bound1, boundn = matrix_bytes / bw1, matrix_bytes / bwn
    rng = np.random.default_rng(0)
    v = -rng.random(model.n_states) * 10
    log_prior = bk.log_of(uniform_policy(model).table)
    horizon = 20
    prior = uniform_policy(model)
    table = np.empty((horizon, model.n_states, model.n_actions))

    rows = [
        ("scipy CSR mat-vec (1 call, 1 core)", lambda: tm @ v),
        ("survival_em mat-vec (row blocks)", lambda: bk.expected_next(model, v)),
        ("hard step: max_a [r + P V] + argmax", lambda: bk.greedy_backup(model, v)),
        ("logsumexp step: log Σ_a π e^(r + P V)", lambda: bk.soft_backup(model, v, log_prior)),
    ]
    results = [(name, *best_and_median(fn, args.repeats)) for name, fn in rows]
    e_best, e_med = best_and_median(
        lambda: soft_bellman_e_step(model, prior, horizon, out=table), max(3, args.repeats // 10))
    results.append((f"soft E-step, per step (T={horizon}, writes π_Q)", e_best / horizon,
                    e_med / horizon))

    print(f"paper grid: S={model.n_states}, A={model.n_actions}, nnz={tm.nnz}; "
          f"matrix read per step: {matrix_bytes / 2**20:.1f} MiB")
    print(f"read bandwidth: 1 core {bw1 / 1e9:.1f} GB/s, {cores} cores {bwn / 1e9:.1f} GB/s; "
          f"bound per step: 1 core {bound1 * 1e3:.2f} ms, {cores} cores {boundn * 1e3:.2f} ms")
    print()
    print(f"{'step':<48} {'best ms':>8} {'median ms':>10} {'× 1-core':>9} {'× all-core':>11}")
    print("-" * 90)
    for name, best, med in results:
        print(f"{name:<48} {best * 1e3:>8.2f} {med * 1e3:>10.2f} {best / bound1:>9.2f} "
              f"{best / boundn:>11.2f}")
    hard = results[2][1]
    lse = results[3][1]
    print(f"\nlogsumexp step / hard step = {lse / hard:.2f}; "
          f"scipy mat-vec / 1-core bound = {results[0][1] / bound1:.2f}")


if __name__ == "__main__":
    main()
