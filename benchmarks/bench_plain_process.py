"""The speed a user's own ``python`` process gets, under each process setting, side by side.

    python benchmarks/bench_plain_process.py [--horizon 100] [--repeats 3]
        [--settings system,tools,numpy-madvise-off] [--cpu-names host,haswell]

Each (setting, CPU target) runs in a fresh child process that imports the package as a
user's script does (no setting switched unless the row says so), builds the paper grid
(fully observed), warms the kernels once, then times each call (best of ``--repeats``):

* the plain stacked-CSR loop ``v = (r + (M @ v).reshape(S, A)).max(1)``, T steps (the
  baseline the goals are ratios of);
* ``value_iteration(model, T)``, and its kernel alone (``hard_backup``, T calls);
* ``run_em(model, T, 1)`` (one EM iteration: the E-step and the record of the new policy),
  best and first call (the first writes its fresh (T, S, A) policy table into memory the
  process has not touched yet: where the page faults cost most);
* ``neg_free_energy_and_grad`` for memoryless logits (one exact value and gradient);
* writing a fresh (T, S, A) float64 table step by step (first call and best): what the page
  faults of an E-step's output cost under the setting.

Settings:

* ``system``: nothing switched: numpy asks the kernel for transparent huge pages on every
  array of 4 MiB or more (``madvise``), and the system's ``enabled``/``defrag`` decide;
* ``tools``: what the command-line tools and the test run do,
  ``survival_em.core.resources.huge_pages_off()`` (prctl: no huge pages for the process);
* ``numpy-madvise-off``: numpy's own switch, ``numpy._core.multiarray._set_madvise_hugepage(False)``.

``--cpu-names``: ``host`` is numba's default (the machine's own CPU); any other name is passed
as ``NUMBA_CPU_NAME`` (with a fresh ``NUMBA_CACHE_DIR``, so the compile is for that target:
e.g. ``haswell`` for AVX2 without AVX-512), to see what a plainer CPU gets. Compile time is
excluded (the warm-up). The goals (issue 22): VI ≥ 3× the plain loop, one EM iteration ≤ 1.0×
it, one value-and-gradient ≤ 0.6× it. Public API only, plus numpy's private huge-page switch
for the one setting that uses it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
setting, horizon, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if setting == "tools":
    from survival_em.core.resources import huge_pages_off
    huge_pages_off()
elif setting == "numpy-madvise-off":
    import numpy
    numpy._core.multiarray._set_madvise_hugepage(False)
import numpy as np
from survival_em import value_iteration
from survival_em.core import kernels
from survival_em.mdp.em import run_em
from survival_em.pomdp.gradient import neg_free_energy_and_grad
from survival_em.worlds.grid import paper_grid

model = paper_grid().fully_observed()
n_s, n_a = model.n_states, model.n_actions
r, m = model.reward, model.transition_matrix
phi = 0.1 * np.random.default_rng(0).standard_normal((model.n_observations, n_a))
theta = np.zeros_like(phi)
z0 = np.zeros(n_s)

def plain():
    v = np.zeros(n_s)
    for _ in range(horizon):
        v = (r + (m @ v).reshape(n_s, n_a)).max(1)

def touch():  # a fresh (T, S, A) table written step by step, as an E-step writes π
    table = np.empty((horizon, n_s, n_a))
    for t in range(horizon):
        table[t] = 1.0

def kernel_alone():
    z = z0
    for _ in range(horizon):
        z, _ = kernels.hard_backup(model, z)

calls = {
    "plain loop": plain,
    "value_iteration": lambda: value_iteration(model, horizon),
    "hard_backup alone": kernel_alone,
    "run_em(1)": lambda: run_em(model, horizon, 1, progress=False),
    "value + gradient": lambda: neg_free_energy_and_grad(model, phi, theta, horizon),
    "fresh table": touch,
}
value_iteration(model, 2); run_em(model, 2, 1, progress=False)  # compile (cached) and warm
neg_free_energy_and_grad(model, phi, theta, 2)
best, first = {}, {}
for _ in range(repeats):  # interleaved rounds: a noisy neighbour slows every row alike
    for name, fn in calls.items():
        t0 = time.perf_counter(); fn(); dt = time.perf_counter() - t0
        best[name] = min(best.get(name, dt), dt)
        first.setdefault(name, dt)
print(json.dumps({"best": best, "first": first, "backend": kernels.backend(model)}))
"""


def _run(setting: str, cpu: str, horizon: int, repeats: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("SURVIVAL_EM_HUGE_PAGES", None)
    with tempfile.TemporaryDirectory() as cache:
        if cpu != "host":
            env["NUMBA_CPU_NAME"] = cpu
            env["NUMBA_CACHE_DIR"] = cache
        out = subprocess.run([sys.executable, "-c", CHILD, setting, str(horizon), str(repeats)],
                             env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"child ({setting}, {cpu}) failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--settings", default="system,tools,numpy-madvise-off")
    parser.add_argument("--cpu-names", default="host")
    args = parser.parse_args(argv)
    with open("/sys/kernel/mm/transparent_hugepage/enabled", encoding="utf-8") as f:
        thp = f.read().strip()
    print(f"paper grid, T = {args.horizon}, best of {args.repeats}; transparent huge pages: {thp}; "
          f"{len(os.sched_getaffinity(0))} cores")
    print()
    print("| setting | CPU target | plain loop s | VI s | kernel alone s | EM(1) s | EM first s | "
          "grad s | fresh table first / best s | VI / loop (≥ 3) | EM / loop (≤ 1.0) | "
          "grad / loop (≤ 0.6) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for cpu in args.cpu_names.split(","):
        for setting in args.settings.split(","):
            res = _run(setting, cpu, args.horizon, args.repeats)
            b = res["best"]
            loop = b["plain loop"]
            vi, em, grad = b["value_iteration"], b["run_em(1)"], b["value + gradient"]
            first = res["first"]["run_em(1)"]

            def goal(ratio, bound, ge):
                met = ratio >= bound if ge else ratio <= bound
                return f"{ratio:.2f}× {'met' if met else 'not met'}"

            print(f"| {setting} | {cpu} | {loop:.2f} | {vi:.2f} | {b['hard_backup alone']:.2f} | "
                  f"{em:.2f} | {first:.2f} | {grad:.2f} | "
                  f"{res['first']['fresh table']:.2f} / {b['fresh table']:.2f} | "
                  f"{goal(loop / vi, 3.0, True)} | "
                  f"{goal(em / loop, 1.0, False)} | {goal(grad / loop, 0.6, False)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
