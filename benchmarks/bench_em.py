"""One EM iteration on the paper grid: the E-step plus the exact evaluation of the new policy.

    python benchmarks/bench_em.py [--horizons 100 200] [--e-step soft-bellman]

Each horizon runs in a fresh subprocess, so its peak resident memory (VmHWM
after the model is built and the counter reset, or ru_maxrss as a fallback) is
its own. The policy table the iteration holds is T·S·A float64; the iteration
writes π_Q over π^k in place, so it needs one table, and the figure to compare
with is peak / table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from survival_em import evaluate
from survival_em.core.policy import Policy
from survival_em.mdp.em import posterior_e_step, soft_bellman_e_step
from survival_em.worlds.grid import paper_grid

horizon, kind = int(sys.argv[1]), sys.argv[2]
model = paper_grid()
model.backward_operator, model.forward_operator  # build the cached operators before measuring
table = np.empty((horizon, model.n_states, model.n_actions))
table[:] = 1.0 / model.n_actions
prior = Policy(table, "state", model.n_actions)  # uniform; the E-step overwrites it in place

def vmhwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) * 1024
    return None

def vmrss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) * 1024
    return None

try:
    open("/proc/self/clear_refs", "w").write("5")
    reset = True
except OSError:
    reset = False
base = vmrss()
step = soft_bellman_e_step if kind == "soft-bellman" else posterior_e_step
t0 = time.perf_counter()
est = step(model, prior, horizon, out=table)
t1 = time.perf_counter()
ev = evaluate(model, est.policy, horizon)
t2 = time.perf_counter()
peak = vmhwm() if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"e_step_s": t1 - t0, "evaluate_s": t2 - t1, "peak_bytes": peak,
                  "base_bytes": base, "table_bytes": table.nbytes, "reset": reset,
                  "log_survival": ev.log_survival, "value": est.value}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[100, 200])
    parser.add_argument("--e-step", choices=["soft-bellman", "posterior"], default="soft-bellman")
    args = parser.parse_args()
    print(f"{'T':>5} {'E-step s':>9} {'ms/step':>8} {'evaluate s':>11} {'total s':>8} "
          f"{'table GiB':>10} {'peak GiB':>9} {'peak/table':>11}")
    print("-" * 80)
    for horizon in args.horizons:
        out = subprocess.run([sys.executable, "-c", CHILD, str(horizon), args.e_step],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        total = r["e_step_s"] + r["evaluate_s"]
        peak = r["peak_bytes"]
        print(f"{horizon:>5} {r['e_step_s']:>9.2f} {r['e_step_s'] / horizon * 1e3:>8.1f} "
              f"{r['evaluate_s']:>11.2f} {total:>8.2f} {r['table_bytes'] / 2**30:>10.2f} "
              f"{peak / 2**30:>9.2f} {peak / r['table_bytes']:>11.2f}"
              + ("" if r["reset"] else "  (ru_maxrss: includes the build)"))
    print("\npeak: the process's peak resident memory during the E-step and evaluation, "
          "model and table included.")


if __name__ == "__main__":
    main()
