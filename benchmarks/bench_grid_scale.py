"""How the paper grid scales: build, value iteration and the survival DP over grid sizes.

Run from the repository root::

    python benchmarks/bench_grid_scale.py [--sizes 3x3,4x3,4x4,5x4,5x5] [--horizon 100]
                                          [--em-max-gb 8] [--timeout 1800]

Each size runs in its own process (so its peak memory is its own): ``paper_grid(width=w,
height=h)`` with the other parameters at their defaults, then ``value_iteration`` and
``survival_dp`` on the fully observed model at T = ``--horizon``, and one ``run_em`` iteration
where its policy tables fit in ``--em-max-gb`` (EM holds a (T, S, A) float64 table per
policy: 8·T·S·A bytes each; larger sizes print the need instead of running). Printed per size:
states, non-zeros, the CSR's bytes, build seconds, VI and DP seconds, nanoseconds per non-zero
per step of VI, and the process's peak resident memory over what ``import survival_em`` takes,
as a multiple of the CSR, after the build, after VI and the DP, and after EM. The rows go to
``benchmarks/RESULTS.md``'s scale section (printed with the date, machine and command).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

CHILD = r"""
import json, resource, sys, time
import survival_em as se
w, h, horizon, em_max = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
t0 = time.perf_counter()
grid = se.paper_grid(width=w, height=h)
build = time.perf_counter() - t0
peak_build = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
m = grid.transition_matrix
csr = m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
mdp = grid.fully_observed()
t0 = time.perf_counter()
vi = se.value_iteration(mdp, horizon)
t_vi = time.perf_counter() - t0
t0 = time.perf_counter()
dp = se.survival_dp(mdp, horizon)
t_dp = time.perf_counter() - t0
peak_solve = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
em_need = 8 * horizon * grid.n_states * grid.n_actions * 3  # prior, posterior and the new policy
t_em = None
if em_need <= em_max * 2**30:
    t0 = time.perf_counter()
    se.run_em(mdp, horizon, iterations=1, progress=False)
    t_em = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(dict(states=grid.n_states, nnz=int(m.nnz), csr=csr, build=build, vi=t_vi, dp=t_dp,
                      em=t_em, em_need=em_need, base=base, peak_build=peak_build,
                      peak_solve=peak_solve, peak=peak,
                      vi_value=float(vi.value), dp_log_survival=float(dp.log_survival))))
"""


def _run(size: str, horizon: int, em_max: float, timeout: float) -> dict:
    w, h = (int(x) for x in size.lower().split("x"))
    try:
        out = subprocess.run([sys.executable, "-c", CHILD, str(w), str(h), str(horizon), str(em_max)],
                             capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"size": size, "error": f"over {timeout:.0f} s"}
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"size": size, "error": f"exit {out.returncode}: {last[:80]}"}
    return {"size": size, **json.loads(out.stdout.strip().splitlines()[-1])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3x3,4x3,4x4,5x4,5x5")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--em-max-gb", type=float, default=8.0)
    ap.add_argument("--timeout", type=float, default=1800.0)
    args = ap.parse_args(argv)
    print(f"# {time.strftime('%Y-%m-%d')} · {platform.processor() or platform.machine()} · "
          f"{os.cpu_count()} cores · load {os.getloadavg()[0]:.1f} · "
          f"python benchmarks/bench_grid_scale.py --sizes {args.sizes} --horizon {args.horizon}")
    head = ("| grid | states | non-zeros | CSR MB | build s | VI s | DP s | ns / nz / step | "
            "EM 1 it s | peak / CSR: build | + VI, DP | + EM |")
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for size in args.sizes.split(","):
        r = _run(size.strip(), args.horizon, args.em_max_gb, args.timeout)
        if "error" in r:
            print(f"| {r['size']} | {r['error']} |")
            continue
        over = [(r[k] - r["base"]) / r["csr"] for k in ("peak_build", "peak_solve", "peak")]
        em = (f"{r['em']:.1f}" if r["em"] is not None
              else f"needs {r['em_need'] / 2**30:.0f} GiB")
        print(f"| {r['size']} | {r['states']:,} | {r['nnz']:,} | {r['csr'] / 1e6:.0f} | "
              f"{r['build']:.1f} | {r['vi']:.1f} | {r['dp']:.1f} | "
              f"{1e9 * r['vi'] / (r['nnz'] * args.horizon):.2f} | {em} | "
              f"{over[0]:.2f} | {over[1]:.2f} | {over[2] if r['em'] is not None else float('nan'):.2f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
