"""Time the vectorised paper-grid build against a naive loop over every state.

Run from the repository root::

    python benchmarks/bench_grid_build.py [--repeat 5] [--naive-budget 30]

Prints best and median wall time of ``paper_grid()`` (time.perf_counter), its
peak traced memory (tracemalloc, one extra run) and the process's peak RSS, then
times a naive reference build once: on the default grid when a timed sample of
states extrapolates to under ``--naive-budget`` seconds, else on a 3x3 grid with
battery_max=30 (and says so).  The naive build loops over every (s, u) in
Python, follows the spec's steps literally, and its transition matrix is
checked against ``paper_grid``'s.
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import time
import tracemalloc
from collections import defaultdict
from pathlib import Path

import numpy as np
import scipy.sparse as sp

try:
    import survival_em  # noqa: F401
except ImportError:  # running from a checkout that is not installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from survival_em.core.model import SurvivalModel  # noqa: E402
from survival_em.worlds.grid import ACTION_LABELS, EAT, GridLayout, paper_grid  # noqa: E402

MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, 1), 3: (0, -1)}


def naive_step(state, u, p):
    """{(x', a', b'', E', c'): probability}, the spec's steps 1-3 in plain Python."""
    width, height, beta = p["width"], p["height"], p["b_drift"]
    n = width * height
    x, a, b, e, _ = state
    if u == EAT:
        x1 = x
        if x == a:
            step1 = [(k, b, 2, 1 / (n - 2)) for k in range(n) if k not in (a, b)]
        elif x == b:
            step1 = [(a, k, 3, 1 / (n - 2)) for k in range(n) if k not in (a, b)]
        else:
            step1 = [(a, b, 1, 1.0)]
    else:
        row, col = divmod(x, width)
        row2, col2 = row + MOVES[u][0], col + MOVES[u][1]
        x1 = row2 * width + col2 if 0 <= row2 < height and 0 <= col2 < width else x
        step1 = [(a, b, 1, 1.0)]
    out = defaultdict(float)
    for a1, b1, c1, p1 in step1:
        e1 = min(p["battery_max"], max(0, e - p["decay"] + (p["recharge"] if c1 == 2 else 0)))
        drift = [(b1, 1 - beta)] + [(k, beta / (n - 2)) for k in range(n) if k not in (a1, b1)]
        for b2, p2 in drift:
            if p1 * p2 > 0:
                out[(x1, a1, b2, e1, c1)] += p1 * p2
    return out


def naive_states(p):
    n = p["width"] * p["height"]
    return [(x, a, b, e, c) for x in range(n) for a in range(n) for b in range(n) if a != b
            for e in range(p["battery_max"] + 1) for c in (1, 2, 3)]


def naive_transitions(p, states, index, sample=None):
    """Per-action COO lists over ``sample`` (default: every state)."""
    rows = [[] for _ in ACTION_LABELS]
    cols = [[] for _ in ACTION_LABELS]
    vals = [[] for _ in ACTION_LABELS]
    for i in range(len(states)) if sample is None else sample:
        for u in range(len(ACTION_LABELS)):
            for nxt, prob in naive_step(states[i], u, p).items():
                rows[u].append(i)
                cols[u].append(index[nxt])
                vals[u].append(prob)
    return rows, cols, vals


def naive_build(p) -> SurvivalModel:
    """The whole model by loops over states (survival, start, observations included)."""
    states = naive_states(p)
    index = {st: i for i, st in enumerate(states)}
    n_s = len(states)
    rows, cols, vals = naive_transitions(p, states, index)
    transitions = [sp.csr_array((vals[u], (rows[u], cols[u])), shape=(n_s, n_s))
                   for u in range(len(ACTION_LABELS))]
    survival = np.array([np.exp(-((e - p["optimum"]) ** 2) / p["scale"])
                         * (p["poison_factor"] if c == 3 else 1.0)
                         for _, _, _, e, c in states])
    starts = [i for i, st in enumerate(states) if st[3] == p["battery_start"] and st[4] == 1]
    initial = np.zeros(n_s)
    initial[starts] = 1.0 / len(starts)
    layout = GridLayout(p["width"], p["height"], p["battery_max"], p["battery_bins"])
    bins = p["battery_bins"]
    obs_cols = [int(layout.observation_index(x, a, b, c, min(bins - 1,
                                                             e * bins // p["battery_max"])))
                for x, a, b, e, c in states]
    obs = sp.csr_array((np.ones(n_s), (np.arange(n_s), obs_cols)),
                       shape=(n_s, layout.n_observations))
    return SurvivalModel(transitions, survival, initial, obs)


def estimate_naive_seconds(p, n_sample=2000, seed=0) -> float:
    states = naive_states(p)
    index = {st: i for i, st in enumerate(states)}
    sample = np.random.default_rng(seed).choice(len(states), n_sample, replace=False)
    t0 = time.perf_counter()
    naive_transitions(p, states, index, sample.tolist())
    return (time.perf_counter() - t0) * len(states) / n_sample


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of paper_grid()")
    ap.add_argument("--naive-budget", type=float, default=30.0,
                    help="run the naive build on the default grid only if it is estimated "
                         "to take fewer seconds than this")
    args = ap.parse_args(argv)

    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        model = paper_grid()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    paper_grid()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

    p = dict(model.metadata["params"])
    estimate = estimate_naive_seconds(p)
    if estimate < args.naive_budget:
        naive_p, where = p, "default grid"
    else:
        naive_p = dict(p, battery_max=30, battery_start=min(p["battery_start"], 30))
        where = (f"3x3 grid with battery_max=30 (the default grid was estimated at "
                 f"{estimate:.0f} s > {args.naive_budget:g} s)")
    t0 = time.perf_counter()
    naive = naive_build(naive_p)
    naive_s = time.perf_counter() - t0
    fast = model if naive_p == p else paper_grid(**naive_p)
    diff = abs(naive.transition_matrix - fast.transition_matrix).max()

    print(f"paper_grid() on {platform.python_implementation()} {platform.python_version()}, "
          f"numpy {np.__version__}, {platform.machine()}")
    print(f"model: {model!r}")
    print()
    print(f"{'build':<34} {'runs':>4} {'best s':>8} {'median s':>9}")
    print(f"{'paper_grid() (vectorised)':<34} {len(times):>4} {min(times):>8.3f} "
          f"{statistics.median(times):>9.3f}")
    print(f"{'naive loop over states':<34} {1:>4} {naive_s:>8.3f} {naive_s:>9.3f}")
    print()
    print(f"naive build on: {where}; S = {naive.n_states:,}")
    print(f"naive estimate for the default grid (2000 sampled states): {estimate:.1f} s")
    print(f"max |naive - paper_grid| over the transition matrix: {diff:.3g}")
    print(f"peak traced memory of one paper_grid(): {peak / 2**20:.0f} MiB; "
          f"process peak RSS: {rss_mib:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
