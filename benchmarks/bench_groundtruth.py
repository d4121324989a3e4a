"""``ground_truth(grid, T)`` part by part, the previous solver paths beside the current ones.

    python benchmarks/bench_groundtruth.py [--horizon 300] [--no-whole]

On the default paper grid (S = 196,344, A = 4), in one process, each part of
``survival_em.rl.reference.ground_truth`` timed (wall and CPU seconds, all threads) as the
current code runs it and, where the code changed, as the previous code ran it:

* the discounted optimum: ``value_iteration(discount=γ)`` (before: ~400 hard backups) against
  ``discounted_optimum`` (now: modified policy iteration), and Howard policy iteration for
  reference, each with its certified ``error_bound``;
* the finite discounted sums of the two time-varying deterministic policies: before, the full
  pass Σ_a π(a|s)(PV)(s, a) with one-hot π (replicated here as the previous code ran it); now
  the chosen rows only;
* the parts the change does not touch (finite VI, survival DP, the four ``evaluate`` calls:
  the uniform policy and the three deterministic ones, read as their actions; the uniform
  policy's discounted solve), timed once and counted in both totals;
* then (unless ``--no-whole``) the whole ``ground_truth(grid, T)`` call as it runs now.

The machine may be shared: compare the ratio column, and read the load averages printed.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from survival_em.core import backups as bk
from survival_em.core.policy import state_policy_at, uniform_policy
from survival_em.mdp.discounted import discounted_optimum, discounted_value
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.rl.reference import ground_truth
from survival_em.worlds.grid import paper_grid

GAMMA, TOL = 0.95, 1e-10


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def old_finite_discounted(model, policy, horizon):
    """The previous ``_finite_discounted``: the full (S·A, S) pass and a one-hot einsum."""
    v = np.zeros(model.n_states)
    for t in range(horizon - 1, -1, -1):
        q = bk.expected_next(model, v)
        q *= GAMMA
        q += model.reward
        v = np.einsum("sa,sa->s", state_policy_at(model, policy, t), q)
    return float(model.initial @ v)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=300)
    parser.add_argument("--no-whole", action="store_true", help="skip the whole ground_truth call")
    args = parser.parse_args(argv)
    horizon = args.horizon
    model, build, _ = timed(paper_grid)
    model = model.fully_observed()  # the MDP planners: its beliefs are point masses (Q6)
    print(f"paper grid S = {model.n_states:,}, A = {model.n_actions}, nnz = "
          f"{model.transition_matrix.nnz:,} (built in {build:.1f} s); T = {horizon}, γ = {GAMMA}, "
          f"tol = {TOL:g}; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    rows = []  # (part, before (wall, cpu) or None, now (wall, cpu), note)

    def shared(name, fn):
        out, wall, cpu = timed(fn)
        rows.append((name, (wall, cpu), (wall, cpu), "unchanged"))
        return out

    vi = shared(f"value_iteration T = {horizon}", lambda: value_iteration(model, horizon))
    dp = shared(f"survival_dp T = {horizon}", lambda: survival_dp(model, horizon))
    old, ow, oc = timed(lambda: value_iteration(model, discount=GAMMA, tol=TOL))
    new, nw, nc = timed(lambda: discounted_optimum(model, GAMMA, tol=TOL))
    rows.append(("discounted optimum", (ow, oc), (nw, nc),
                 f"VI {old.iterations} sweeps, bound {old.error_bound:.1e} -> MPI "
                 f"{new.iterations} backups, bound {new.error_bound:.1e}"))
    howard, hw, hc = timed(lambda: discounted_optimum(model, GAMMA, tol=TOL,
                                                      method="policy_iteration"))
    rows.append(("  (Howard PI, not used)", None, (hw, hc),
                 f"{howard.iterations} evaluations, bound {howard.error_bound:.1e}"))
    gap = float(np.max(np.abs(old.state_values - new.state_values)))
    for name, pol in (("VI", vi.policy), ("DP", dp.policy)):
        before, bw, bc = timed(lambda pol=pol: old_finite_discounted(model, pol, horizon))
        now, aw, ac = timed(lambda pol=pol: discounted_value(model, pol, GAMMA, horizon=horizon))
        rows.append((f"finite discounted sum, {name} policy", (bw, bc), (aw, ac),
                     f"|before - now| = {abs(before - now.value):.1e}"))
    uniform = uniform_policy(model)
    shared("evaluate, uniform policy", lambda: evaluate(model, uniform, horizon))
    for name, pol in (("VI", vi.policy), ("DP", dp.policy), ("greedy", new.policy)):
        shared(f"evaluate, {name} policy", lambda pol=pol: evaluate(model, pol, horizon))
    shared("discounted value, uniform", lambda: discounted_value(model, uniform, GAMMA, tol=TOL))
    greedy_old, gw, gc = timed(lambda: discounted_value(model, old.policy, GAMMA, tol=TOL,
                                                        guess=old.state_values))
    greedy_new, g2w, g2c = timed(lambda: discounted_value(model, new.policy, GAMMA, tol=TOL,
                                                          guess=new.state_values))
    rows.append(("discounted value, greedy (guess V)", (gw, gc), (g2w, g2c),
                 f"bounds {greedy_old.error_bound:.1e} / {greedy_new.error_bound:.1e}"))

    header = f"{'part':<38} {'before wall':>11} {'cpu':>7} {'now wall':>9} {'cpu':>7} {'cpu ratio':>9}  note"
    print(header)
    print("-" * (len(header) + 40))
    totals = np.zeros(4)
    for name, before, now, note in rows:
        counted = not name.startswith("  (")
        if before is None:
            cells = f"{'':>11} {'':>7}"
        else:
            cells = f"{before[0]:>11.1f} {before[1]:>7.1f}"
            if counted:
                totals[:2] += before
        if counted:
            totals[2:] += now
        ratio = "" if before is None else f"{before[1] / now[1]:>9.2f}"
        print(f"{name:<38} {cells} {now[0]:>9.1f} {now[1]:>7.1f} {ratio:>9}  {note}")
    print(f"{'total of the parts':<38} {totals[0]:>11.1f} {totals[1]:>7.1f} {totals[2]:>9.1f} "
          f"{totals[3]:>7.1f} {totals[1] / totals[3]:>9.2f}")
    print(f"max |V_VI − V_MPI| = {gap:.1e} (≤ the sum of their bounds "
          f"{old.error_bound + new.error_bound:.1e})")
    if not args.no_whole:
        gt, wall, cpu = timed(lambda: ground_truth(model, horizon, GAMMA, tol=TOL))
        print(f"whole ground_truth(grid, {horizon}) now: {wall:.1f} s wall, {cpu:.1f} s CPU; "
              f"max discounted value {gt.max_discounted_value:.12f} ± {gt.max_discounted_error_bound:.1e}")
    print(f"load average at the end: {os.getloadavg()[0]:.2f} (2 cores shared: wall > cpu/2 "
          "means other jobs ran)")


if __name__ == "__main__":
    main()
