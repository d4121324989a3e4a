"""The exact scoring of one agent on the default paper grid: time and peak memory.

    python benchmarks/bench_scoring.py [--horizons 100 500] [--max-count 50] [--epsilon 0.1]

For each horizon T and each agent (the uniform random policy over states, and the
ε-greedy observation policy of a random Q-table, N(0, 1) entries, seed 0), two
fresh subprocesses, so that each peak is its own:

1. ``score_policy`` without a precomputed ground truth (so it runs
   ``ground_truth``: finite and discounted value iteration, the survival DP and the
   exact evaluation of their policies and of the uniform one), then
   ``score_policy`` again with that ground truth (the cost of scoring one more
   agent);
2. ``grid_lifetime_stats`` with the stated ``max_count`` (battery at death, the
   distributions of the numbers of A and B eaten).

Peak: the process's peak resident memory during the call (VmHWM after resetting
it, model and any ground truth already held included; ru_maxrss as a fallback,
which includes the build).  "base" is the resident memory before the call.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from survival_em import uniform_policy
from survival_em.worlds.grid import paper_grid
from survival_em.rl.lifetime import grid_lifetime_stats
from survival_em.rl.scoring import q_table_policy, score_policy

horizon, agent, task, max_count, epsilon = (int(sys.argv[1]), sys.argv[2], sys.argv[3],
                                            int(sys.argv[4]), float(sys.argv[5]))
model = paper_grid()
if agent == "uniform":
    policy = uniform_policy(model)
else:
    q = np.random.default_rng(0).normal(size=(model.n_observations, model.n_actions))
    policy = q_table_policy(model, q, epsilon=epsilon)

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
    return None

def measure(fn):
    try:
        open("/proc/self/clear_refs", "w").write("5")
        reset = True
    except OSError:
        reset = False
    base = status("VmRSS")
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = status("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out, {"seconds": seconds, "cpu": cpu, "peak": peak, "base": base, "reset": reset}

result = {}
if task == "score":
    first, result["no_gt"] = measure(lambda: score_policy(model, policy, horizon))
    again, result["gt"] = measure(
        lambda: score_policy(model, policy, horizon, ground_truth=first.ground_truth))
    result["values"] = {"median": again.median_lifetime, "log_survival": again.log_survival,
                        "regret_log_survival": again.regret.log_survival,
                        "discounted_value": again.discounted_value,
                        "discounted_error_bound": again.discounted_error_bound}
else:
    stats, result["lifetime"] = measure(
        lambda: grid_lifetime_stats(model, policy, horizon, max_count=max_count))
    result["values"] = {"battery_mean": stats.battery_at_death_mean,
                        "eaten_a": stats.eaten_a.expected, "eaten_b": stats.eaten_b.expected,
                        "mass_at_cap_a": stats.eaten_a.mass_at_cap}
print(json.dumps(result))
"""


def _child(horizon: int, agent: str, task: str, max_count: int, epsilon: float) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(horizon), agent, task, str(max_count),
                          str(epsilon)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[100, 500])
    parser.add_argument("--max-count", type=int, default=50)
    parser.add_argument("--epsilon", type=float, default=0.1)
    args = parser.parse_args()
    gib = 2.0 ** 30
    agents = {"uniform": "uniform", "egreedy": f"ε-greedy Q (ε={args.epsilon:g})"}
    print(f"default paper grid (S = 196,344); grid_lifetime_stats with max_count = {args.max_count}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start")
    print(f"{'':<25} {'score, no GT':^24} {'score, GT':^24} {'lifetime stats':^33}")
    print(f"{'T':>4} {'agent':<20} {'wall s':>7} {'cpu s':>7} {'GiB':>8} {'wall s':>7} {'cpu s':>7} "
          f"{'GiB':>8} {'wall s':>7} {'cpu s':>7} {'ms/step':>8} {'GiB':>8}  median  E[#A]  E[#B]  "
          f"battery")
    print("-" * 150)
    for horizon in args.horizons:
        for agent, label in agents.items():
            score = _child(horizon, agent, "score", args.max_count, args.epsilon)
            life = _child(horizon, agent, "lifetime", args.max_count, args.epsilon)
            ng, g, lt = score["no_gt"], score["gt"], life["lifetime"]
            sv, lv = score["values"], life["values"]
            median = "-" if sv["median"] is None else str(sv["median"])
            flag = "" if all(r["reset"] for r in (ng, g, lt)) else "  (ru_maxrss)"
            cells = " ".join(f"{r['seconds']:>7.1f} {r['cpu']:>7.1f} {r['peak'] / gib:>8.2f}"
                             for r in (ng, g))
            print(f"{horizon:>4} {label:<20} {cells} {lt['seconds']:>7.1f} {lt['cpu']:>7.1f} "
                  f"{lt['seconds'] / horizon * 1e3:>8.0f} {lt['peak'] / gib:>8.2f}  {median:>6} "
                  f"{lv['eaten_a']:>6.3f} {lv['eaten_b']:>6.3f} {lv['battery_mean']:>7.2f}{flag}",
                  flush=True)
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    print("\nscore, no GT: score_policy computing its own ground truth; score, GT: with a precomputed "
          "one (one more agent).\nlifetime: grid_lifetime_stats, ms/step = its time / T (set-up "
          "included). GiB: the process's peak resident memory during the call.\n"
          "cpu s: the process's CPU time (all threads); wall > cpu means the machine was shared.")


if __name__ == "__main__":
    main()
